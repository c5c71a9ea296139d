//! `a * b + c` rounded once (fused multiply-add), with the same bits on every
//! target: the convolution's portable path uses it, and its SIMD paths use the
//! vector fused multiply-add instructions, which round the same way, so every
//! path and target gives the same results.
//!
//! With `std`, [`f32::mul_add`] (inlined to `vfmadd` where the caller's target
//! features have FMA, which lets the loops around it vectorise). Without it,
//! `core` has no fused multiply-add, so: one `vfma.f32` on Arm with an FPv4 /
//! FPv5 unit (Cortex-M4F / M7), `libm::fmaf` elsewhere (`fmadd` on aarch64,
//! the FMA instruction or an exact software fallback on x86_64).

/// `a * b + c` with a single rounding.
#[inline(always)]
pub fn mul_add(a: f32, b: f32, c: f32) -> f32 {
    imp(a, b, c)
}

#[cfg(feature = "std")]
#[inline(always)]
fn imp(a: f32, b: f32, c: f32) -> f32 {
    a.mul_add(b, c)
}

#[cfg(all(not(feature = "std"), target_arch = "arm", target_abi = "eabihf"))]
#[inline(always)]
#[allow(unsafe_code)]
fn imp(a: f32, b: f32, c: f32) -> f32 {
    let mut acc = c.to_bits();
    // SAFETY: the hard-float ABI guarantees a VFP unit; `vfma.f32` (VFPv4,
    // present in the FPv4-SP / FPv5 units of the eabihf M-profile targets)
    // reads and writes only the registers named here, which are declared
    // clobbered, and touches no memory. Rust's `sreg` class needs the `vfp2`
    // feature (double precision), which these targets lack, hence the moves
    // through core registers.
    unsafe {
        core::arch::asm!(
            "vmov s13, {acc}",
            "vmov s14, {a}",
            "vmov s15, {b}",
            "vfma.f32 s13, s14, s15",
            "vmov {acc}, s13",
            acc = inout(reg) acc,
            a = in(reg) a.to_bits(),
            b = in(reg) b.to_bits(),
            out("s13") _,
            out("s14") _,
            out("s15") _,
            options(pure, nomem, nostack),
        );
    }
    f32::from_bits(acc)
}

#[cfg(all(not(feature = "std"), not(all(target_arch = "arm", target_abi = "eabihf"))))]
#[inline(always)]
fn imp(a: f32, b: f32, c: f32) -> f32 {
    libm::fmaf(a, b, c)
}

#[cfg(test)]
mod tests {
    use super::mul_add;

    #[test]
    fn rounds_once() {
        // (1 + 2^-12)^2 = 1 + 2^-11 + 2^-24: the product alone rounds the 2^-24
        // away (ties to even), the fused form keeps it against -1.
        let a = 1.0 + f32::EPSILON * 2048.0;
        let fused = mul_add(a, a, -1.0);
        assert_eq!(fused, 2f32.powi(-11) + 2f32.powi(-24));
        assert_ne!(fused, a * a - 1.0);
    }
}
