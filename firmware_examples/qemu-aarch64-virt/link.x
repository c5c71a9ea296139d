/* QEMU virt: RAM at 0x4000_0000 (the DTB sits at its start), 128 MiB. */
ENTRY(_start)

MEMORY
{
    RAM : ORIGIN = 0x40080000, LENGTH = 126M
}

STACK_SIZE = 256K;

SECTIONS
{
    .text : ALIGN(4096)
    {
        KEEP(*(.text.boot))
        *(.text .text.*)
    } > RAM

    .rodata : ALIGN(64)
    {
        *(.rodata .rodata.*)
    } > RAM

    .data : ALIGN(64)
    {
        *(.data .data.*)
    } > RAM

    .bss (NOLOAD) : ALIGN(64)
    {
        __bss_start = .;
        *(.bss .bss.*)
        *(COMMON)
        . = ALIGN(16);
        __bss_end = .;
    } > RAM

    .stack (NOLOAD) : ALIGN(16)
    {
        __stack_bottom = .;
        . += STACK_SIZE;
        __stack_top = .;
    } > RAM

    /DISCARD/ : { *(.eh_frame*) *(.comment) }
}
