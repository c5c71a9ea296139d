/* QEMU mps2-an500 (Cortex-M7): 4 MiB at 0x0 (code, read-only data), 4 MiB
   SRAM at 0x2000_0000 (stack, arena in .bss), 16 MiB at 0x6000_0000 (the
   fp16 weight blob, which needs 5.6 MiB). */
MEMORY
{
    FLASH  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM    : ORIGIN = 0x20000000, LENGTH = 4M
    EXTRAM : ORIGIN = 0x60000000, LENGTH = 16M
}

/* After cortex-m-rt's .uninit, so reset code never zeroes across the gap. */
SECTIONS
{
    .weights : ALIGN(64)
    {
        KEEP(*(.weights .weights.*))
    } > EXTRAM
} INSERT AFTER .uninit;

/* The insertion above moves the location counter into EXTRAM, where
   cortex-m-rt would otherwise put the heap start and the stack end: keep
   both right after the static data in RAM. */
__sheap = __euninit;
_stack_end = __euninit;
