//! Bare-metal aarch64 (QEMU `virt`, Cortex-A53): runs the generated
//! CGI-Stereo kernel at 64x128 on the embedded Middlebury pair, prints a
//! checksum, a summary of the disparity, the generic-timer ticks and the
//! stack it used, and exits (semihosting) with 0 only if the disparity is
//! bit-identical to the host's result for the same input (with feature
//! `fp16-arith`: within [`FP16_ARITH_REL_L2`] of it).
//!
//! Startup (`_start`): stack pointer, FP/SIMD enabled (CPACR_EL1.FPEN),
//! exception vectors that report and exit, `.bss` cleared, stack painted.
//! The image brings its own `memset` and `memcpy` (`mem`), checked before
//! the inference.

#![no_std]
#![no_main]

mod mem;
mod semihosting;
mod startup;

use core::fmt::Write;

include!(concat!(env!("OUT_DIR"), "/kernel.rs"));

/// A 64-byte aligned copy of an embedded file.
#[repr(C, align(64))]
struct Aligned<T: ?Sized>(T);

static LEFT: Aligned<[u8; kernel::INPUT_LEN]> = Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/left.rgb")));
static RIGHT: Aligned<[u8; kernel::INPUT_LEN]> = Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/right.rgb")));
static EXPECTED: Aligned<[u8; kernel::OUTPUT_LEN * 4]> =
    Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/expected.f32")));

/// Largest relative L2 difference of the disparity from the host's allowed
/// in an image built with the runtime's `fp16-arith` feature, from the error
/// model of the verification suite (`tests/src/tolerance.rs`): the host sums
/// in f32, this image each stretch of at most `K = 32` taps in fp16, which
/// adds about `sqrt(K) u / sqrt(3)` relative rms per rounding layer (`u =
/// 2^-11`); over the disparity's `L = 116` rounding layers of the bundled
/// fused model, with the suite's factor 2, `2 * 116 * sqrt(32) * 2^-11 /
/// sqrt(3) = 0.37`. The Winograd products in fp16 also round their
/// transformed input to fp16, one more `u` per value, under the stretch's
/// `sqrt(32) / sqrt(3) u = 3.3 u`; the bound is kept. The depthwise 3x3
/// layers' sums in fp16 (nine taps and the bias) are within a stretch.
/// Measured at 64x128: 7.8e-3 (8.2e-3 before the depthwise layers were fp16,
/// 8.1e-3 before the Winograd products were). The kernel and the depthwise
/// layers are held bit for bit to software models of their arithmetic by
/// the runtime's tests, the Winograd products to a bound of fp16 arithmetic.
#[cfg(feature = "fp16-arith")]
const FP16_ARITH_REL_L2: f64 = 0.37;

/// Exit codes.
const PASS: u32 = 0;
const MISMATCH: u32 = 1;
const KERNEL_ERROR: u32 = 2;
const MEM_ERROR: u32 = 4;

/// Generic timer count (CNTVCT_EL0) and frequency (CNTFRQ_EL0).
fn timer() -> (u64, u64) {
    let (count, freq): (u64, u64);
    // SAFETY: reading the virtual counter and its frequency has no side effects;
    // both are accessible at EL1.
    unsafe {
        core::arch::asm!("isb", "mrs {c}, cntvct_el0", "mrs {f}, cntfrq_el0", c = out(reg) count, f = out(reg) freq, options(nomem, nostack));
    }
    (count, freq)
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

/// Entry from `startup`: returns the exit code.
#[no_mangle]
extern "C" fn main() -> u32 {
    let mut line = semihosting::Line::new();
    // The arena and the output live in .bss, as firmware would keep them.
    static mut ARENA: kernel::Arena = kernel::Arena::new();
    static mut DISPARITY: [f32; kernel::OUTPUT_LEN] = [0.0; kernel::OUTPUT_LEN];
    // SAFETY: single core, no interrupts, and these are the only references
    // ever taken to the two statics.
    let (arena, disparity) =
        unsafe { (&mut *core::ptr::addr_of_mut!(ARENA), &mut *core::ptr::addr_of_mut!(DISPARITY)) };

    let _ = writeln!(
        line,
        "cgi-stereo on qemu-aarch64-virt: {}x{}, arena {} B, weights {} B, {} MACs",
        kernel::HEIGHT,
        kernel::WIDTH,
        kernel::ARENA_BYTES,
        kernel::WEIGHT_BYTES,
        kernel::MACS
    );
    line.flush();
    if !mem::self_test() {
        let _ = writeln!(line, "FAIL: memset or memcpy wrote the wrong bytes");
        line.flush();
        return MEM_ERROR;
    }
    let (t0, freq) = timer();
    inference_begin();
    let result = kernel::infer_rgb8(arena, &LEFT.0, &RIGHT.0, disparity);
    inference_end();
    let (t1, _) = timer();
    if let Err(e) = result {
        let _ = writeln!(line, "FAIL: kernel error: {e}");
        line.flush();
        return KERNEL_ERROR;
    }
    let ticks = t1.wrapping_sub(t0);

    let check = firmware_support::check(disparity, &EXPECTED.0);
    let ms = ticks.saturating_mul(1000).checked_div(freq).unwrap_or(0);
    let _ = writeln!(line, "timer: {ticks} ticks at {freq} Hz = {ms} ms (emulated)");
    line.flush();
    let _ = writeln!(line, "stack: {} of {} bytes used", startup::stack_used(), startup::stack_size());
    line.flush();
    // With fp16 arithmetic the result is not the host's bits: held to a
    // tolerance instead (see FP16_ARITH_REL_L2).
    #[cfg(feature = "fp16-arith")]
    let (passed, _) = {
        let within = check.within(FP16_ARITH_REL_L2);
        (within.passed(), writeln!(line, "{within}"))
    };
    #[cfg(not(feature = "fp16-arith"))]
    let (passed, _) = (check.passed(), writeln!(line, "{check}"));
    line.flush();
    if passed {
        PASS
    } else {
        MISMATCH
    }
}

#[panic_handler]
fn panic(_info: &core::panic::PanicInfo) -> ! {
    semihosting::write("PANIC\n\0");
    semihosting::exit(101)
}
