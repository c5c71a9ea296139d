//! Cortex-M7 (QEMU mps2-an500): runs the generated CGI-Stereo kernel at
//! 64x128 on the embedded Middlebury pair, weights in external RAM, arena in
//! SRAM; prints a checksum, a disparity summary and the stack it used, and
//! exits (semihosting) with success only if the disparity is bit-identical to
//! the host's result for the same input.

#![no_std]
#![no_main]

use core::fmt::Write;

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hio};

include!(concat!(env!("OUT_DIR"), "/kernel.rs"));

/// A 64-byte aligned copy of an embedded file.
#[repr(C, align(64))]
struct Aligned<T: ?Sized>(T);

static LEFT: Aligned<[u8; kernel::INPUT_LEN]> = Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/left.rgb")));
static RIGHT: Aligned<[u8; kernel::INPUT_LEN]> = Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/right.rgb")));
static EXPECTED: Aligned<[u8; kernel::OUTPUT_LEN * 4]> =
    Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/expected.f32")));

/// Pattern the free stack is filled with before the inference.
const PAINT: u32 = 0x5a5a_5a5a;

extern "C" {
    /// End of .bss/.uninit: the stack grows down towards it (cortex-m-rt).
    static __sheap: u32;
    /// Initial stack pointer (top of RAM).
    static _stack_start: u32;
}

/// Fill the unused stack, from the end of static data to just below the current frame.
fn paint_stack() {
    let low = core::ptr::addr_of!(__sheap) as usize;
    let sp = cortex_m::register::msp::read() as usize - 256;
    let mut p = low.next_multiple_of(4);
    while p < sp {
        // SAFETY: [__sheap, sp) is RAM between the static data and the
        // current frame, which nothing else uses.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Bytes of stack used since painting: from the top down to the lowest changed word.
fn stack_used() -> usize {
    let low = core::ptr::addr_of!(__sheap) as usize;
    let top = core::ptr::addr_of!(_stack_start) as usize;
    let mut p = low.next_multiple_of(4);
    // SAFETY: reads of the painted region only.
    while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    top - p
}

/// Marker for instruction counting (`tools/count-instructions.sh`): entered
/// right before the inference. `black_box` keeps the call from being removed,
/// and the two markers differ so the linker cannot merge them.
#[inline(never)]
#[no_mangle]
extern "C" fn inference_begin() {
    core::hint::black_box(1u32);
}

/// Marker entered right after the inference.
#[inline(never)]
#[no_mangle]
extern "C" fn inference_end() {
    core::hint::black_box(2u32);
}

#[entry]
fn main() -> ! {
    static mut ARENA: kernel::Arena = kernel::Arena::new();
    static mut DISPARITY: [f32; kernel::OUTPUT_LEN] = [0.0; kernel::OUTPUT_LEN];
    // cortex-m-rt turns `static mut` inside #[entry] into safe &'static mut.
    let (arena, disparity): (&'static mut kernel::Arena, &'static mut [f32; kernel::OUTPUT_LEN]) = (ARENA, DISPARITY);
    let Ok(mut out) = hio::hstdout() else { finish(false) };
    let _ = writeln!(
        out,
        "cgi-stereo on cortex-m7 (mps2-an500): {}x{}, arena {} B in SRAM at {:#x}, weights {} B, {} MACs",
        kernel::HEIGHT,
        kernel::WIDTH,
        kernel::ARENA_BYTES,
        arena as *const _ as usize,
        kernel::WEIGHT_BYTES,
        kernel::MACS
    );
    paint_stack();
    inference_begin();
    let result = kernel::infer_rgb8(arena, &LEFT.0, &RIGHT.0, disparity);
    inference_end();
    let used = stack_used();
    if let Err(e) = result {
        let _ = writeln!(out, "FAIL: kernel error: {e}");
        finish(false);
    }
    let check = firmware_support::check(disparity, &EXPECTED.0);
    let _ = writeln!(out, "stack: {used} bytes used");
    let _ = writeln!(out, "{check}");
    finish(check.passed())
}

/// Exit QEMU: status 0 on success, 1 on failure.
fn finish(success: bool) -> ! {
    debug::exit(if success { debug::EXIT_SUCCESS } else { debug::EXIT_FAILURE });
    loop {
        cortex_m::asm::nop();
    }
}

#[cortex_m_rt::exception]
unsafe fn HardFault(frame: &cortex_m_rt::ExceptionFrame) -> ! {
    if let Ok(mut out) = hio::hstdout() {
        let _ = writeln!(out, "HARDFAULT at pc={:#x}", frame.pc());
    }
    finish(false)
}

#[panic_handler]
fn panic(_info: &core::panic::PanicInfo) -> ! {
    if let Ok(mut out) = hio::hstdout() {
        let _ = out.write_str("PANIC\n");
    }
    finish(false)
}
