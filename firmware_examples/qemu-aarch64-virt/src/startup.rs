//! Reset code, exception vectors and stack painting.

use crate::semihosting;

/// Pattern the stack is filled with before `main`.
const PAINT: u64 = 0x5a5a_5a5a_5a5a_5a5a;

/// MAIR_EL1: attribute 0 Device-nGnRnE, attribute 1 Normal memory,
/// write-back read/write-allocate inner and outer.
const MAIR: u64 = 0xff << 8;

/// TCR_EL1: 32-bit addresses from TTBR0 (T0SZ = 32, so translation starts at
/// level 1), 4 KiB granule, walks write-back cacheable and inner shareable;
/// TTBR1 walks disabled (EPD1).
const TCR: u64 = 32 | (1 << 8) | (1 << 10) | (3 << 12) | (1 << 23);

/// Block descriptor bits: valid block, access flag.
const BLOCK: u64 = 1 | (1 << 10);

/// 0..1 GiB (flash, UART and the other devices of `virt`): Device-nGnRnE,
/// never executable.
const DEVICE_BLOCK: u64 = BLOCK | (1 << 53) | (1 << 54);

/// 1..2 GiB (RAM at 0x4000_0000): Normal (attribute 1), inner shareable.
const RAM_BLOCK: u64 = 0x4000_0000 | BLOCK | (1 << 2) | (3 << 8);

extern "C" {
    static __stack_bottom: u8;
    static __stack_top: u8;
}

core::arch::global_asm!(
    r#"
    .section .text.boot, "ax"
    .global _start
_start:
    ldr x0, =__stack_top
    mov sp, x0
    // FP/SIMD: CPACR_EL1.FPEN = 0b11 (no traps at EL0/EL1), before any Rust code.
    mov x0, #(3 << 20)
    msr cpacr_el1, x0
    isb
    // MMU on with an identity map (`boot_tables`), data and instruction
    // caches on, alignment checks off: RAM becomes Normal write-back memory,
    // where unaligned loads and stores are allowed (the code is built without
    // `strict-align`, see .cargo/config.toml). With the MMU off every access
    // is Device memory, which faults on any unaligned access, and the caches
    // of a real Cortex-A stay off.
    ldr x0, ={mair}
    msr mair_el1, x0
    ldr x0, ={tcr}
    msr tcr_el1, x0
    ldr x0, =boot_tables
    msr ttbr0_el1, x0
    isb
    tlbi vmalle1
    dsb nsh
    isb
    mrs x0, sctlr_el1
    orr x0, x0, #(1 << 0)   // M: MMU
    orr x0, x0, #(1 << 2)   // C: data cache
    orr x0, x0, #(1 << 12)  // I: instruction cache
    bic x0, x0, #(1 << 1)   // A: no alignment check
    msr sctlr_el1, x0
    isb
    ldr x0, =vectors
    msr vbar_el1, x0
    isb
    // Clear .bss.
    ldr x0, =__bss_start
    ldr x1, =__bss_end
1:  cmp x0, x1
    b.hs 2f
    str xzr, [x0], #8
    b 1b
2:  // Paint the stack below the current frame.
    ldr x0, =__stack_bottom
    mov x1, sp
    sub x1, x1, #64
    ldr x2, ={paint}
3:  cmp x0, x1
    b.hs 4f
    str x2, [x0], #8
    b 3b
4:  bl main
    bl exit_with
5:  b 5b

    // 16 entries of 0x80 bytes, table aligned to 2 KiB.
    .balign 0x800
vectors:
    .set i, 0
    .rept 16
    .balign 0x80
    mov x0, #i
    mrs x1, esr_el1
    mrs x2, elr_el1
    mrs x3, far_el1
    b on_exception
    .set i, i + 1
    .endr

    // Level-1 translation table of 4 one-GiB blocks (32-bit addresses).
    .section .rodata.boot_tables, "a"
    .balign 4096
boot_tables:
    .quad {device_block}
    .quad {ram_block}
    .quad 0
    .quad 0
"#,
    paint = const PAINT,
    mair = const MAIR,
    tcr = const TCR,
    device_block = const DEVICE_BLOCK,
    ram_block = const RAM_BLOCK,
);

/// Exit with `main`'s return value.
#[no_mangle]
extern "C" fn exit_with(code: u32) -> ! {
    semihosting::exit(code)
}

/// Any exception: report it and exit with status 3.
#[no_mangle]
extern "C" fn on_exception(kind: u64, esr: u64, elr: u64, far: u64) -> ! {
    use core::fmt::Write;
    let mut line = semihosting::Line::new();
    let _ = writeln!(line, "EXCEPTION: vector {kind} esr={esr:#x} elr={elr:#x} far={far:#x}");
    line.flush();
    semihosting::exit(3)
}

/// Bytes of the stack region.
pub fn stack_size() -> usize {
    core::ptr::addr_of!(__stack_top) as usize - core::ptr::addr_of!(__stack_bottom) as usize
}

/// Highest stack use since reset: bytes above the lowest overwritten paint word.
pub fn stack_used() -> usize {
    // SAFETY: the stack region [__stack_bottom, __stack_top) is ours; words
    // below the current frame are only read.
    unsafe {
        let bottom = core::ptr::addr_of!(__stack_bottom) as *const u64;
        let words = stack_size() / 8;
        let mut untouched = 0;
        while untouched < words && core::ptr::read_volatile(bottom.add(untouched)) == PAINT {
            untouched += 1;
        }
        stack_size() - untouched * 8
    }
}
