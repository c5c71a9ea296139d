//! `memset` and `memcpy` for the image, in 16-byte vector stores, the way a
//! firmware's C library provides them (newlib's and picolibc's aarch64 ones
//! are assembly too). Without them the image links compiler_builtins'
//! generic fallbacks (weak symbols, which these replace), which store eight
//! bytes per three instructions: in the Cortex-A76 fp16 image's 64x128
//! inference, `memset` (mostly the runtime's zeroed stack arrays) and
//! `memcpy` then ran 7.5 M and 3.1 M guest instructions, with these 1.8 M
//! and 0.7 M.
//!
//! Both handle any length and alignment: a loop of 64 bytes per iteration,
//! then the last 64 bytes (or, below 64, a first and a last piece of the
//! largest power of two that fits, overlapping in the middle) stored from
//! the end. Unaligned accesses are allowed: `_start` turns the MMU on with
//! Normal memory and alignment checks off before any Rust code runs.
//! [`self_test`] checks every length up to 200 at every alignment of 16.

core::arch::global_asm!(
    r#"
    .section .text.memset, "ax"
    .global memset
    .type memset, %function
    .balign 16
memset:
    dup v0.16b, w1
    add x9, x0, x2
    cmp x2, #64
    b.lo 5f
    mov x8, x0
    sub x10, x9, #64
1:  stp q0, q0, [x8]
    stp q0, q0, [x8, #32]
    add x8, x8, #64
    cmp x8, x10
    b.lo 1b
    stp q0, q0, [x10]
    stp q0, q0, [x10, #32]
    ret
5:  cmp x2, #32
    b.lo 6f
    stp q0, q0, [x0]
    stp q0, q0, [x9, #-32]
    ret
6:  cmp x2, #16
    b.lo 7f
    str q0, [x0]
    str q0, [x9, #-16]
    ret
7:  cmp x2, #8
    b.lo 8f
    str d0, [x0]
    str d0, [x9, #-8]
    ret
8:  cmp x2, #4
    b.lo 9f
    str s0, [x0]
    str s0, [x9, #-4]
    ret
9:  cbz x2, 10f
    strb w1, [x0]
    strb w1, [x9, #-1]
    cmp x2, #3
    b.lo 10f
    strb w1, [x0, #1]
10: ret
    .size memset, . - memset

    .section .text.memcpy, "ax"
    .global memcpy
    .type memcpy, %function
    .balign 16
memcpy:
    add x9, x0, x2
    add x11, x1, x2
    cmp x2, #64
    b.lo 5f
    mov x8, x0
    mov x10, x1
    sub x12, x9, #64
1:  ldp q0, q1, [x10]
    ldp q2, q3, [x10, #32]
    stp q0, q1, [x8]
    stp q2, q3, [x8, #32]
    add x8, x8, #64
    add x10, x10, #64
    cmp x8, x12
    b.lo 1b
    ldp q0, q1, [x11, #-64]
    ldp q2, q3, [x11, #-32]
    stp q0, q1, [x12]
    stp q2, q3, [x12, #32]
    ret
5:  cmp x2, #32
    b.lo 6f
    ldp q0, q1, [x1]
    ldp q2, q3, [x11, #-32]
    stp q0, q1, [x0]
    stp q2, q3, [x9, #-32]
    ret
6:  cmp x2, #16
    b.lo 7f
    ldr q0, [x1]
    ldr q1, [x11, #-16]
    str q0, [x0]
    str q1, [x9, #-16]
    ret
7:  cmp x2, #8
    b.lo 8f
    ldr d0, [x1]
    ldr d1, [x11, #-8]
    str d0, [x0]
    str d1, [x9, #-8]
    ret
8:  cmp x2, #4
    b.lo 9f
    ldr s0, [x1]
    ldr s1, [x11, #-4]
    str s0, [x0]
    str s1, [x9, #-4]
    ret
9:  cbz x2, 10f
    ldrb w12, [x1]
    ldrb w13, [x11, #-1]
    cmp x2, #3
    b.lo 11f
    ldrb w14, [x1, #1]
    strb w14, [x0, #1]
11: strb w12, [x0]
    strb w13, [x9, #-1]
10: ret
    .size memcpy, . - memcpy
"#
);

/// Longest length [`self_test`] checks.
const MAX_LEN: usize = 200;
/// Room for every checked length at every offset, with guard bytes around.
const BUF: usize = MAX_LEN + 64;

/// Whether `memset` and `memcpy` write exactly the bytes asked for, with the
/// right values, for every length up to [`MAX_LEN`] at each offset of 0..16
/// (a byte past either end changed, or one inside wrong, fails).
pub fn self_test() -> bool {
    let mut src = [0u8; BUF];
    for (i, s) in src.iter_mut().enumerate() {
        *s = (i * 7 + 3) as u8;
    }
    for len in 0..=MAX_LEN {
        for at in 0..16 {
            let (len, at) = (core::hint::black_box(len), core::hint::black_box(at));
            let mut dst = [0xeeu8; BUF];
            // SAFETY: `at + len <= 16 + MAX_LEN < BUF`: inside `dst`.
            unsafe { core::ptr::write_bytes(dst.as_mut_ptr().add(at), 0x5a, len) };
            let set_ok =
                dst.iter().enumerate().all(|(i, &v)| v == if (at..at + len).contains(&i) { 0x5a } else { 0xee });
            let mut dst = [0xeeu8; BUF];
            let from = 31 - at;
            // SAFETY: `at + len` and `from + len` are at most `31 + MAX_LEN
            // < BUF`; the arrays are distinct, so the ranges do not overlap.
            unsafe { core::ptr::copy_nonoverlapping(src.as_ptr().add(from), dst.as_mut_ptr().add(at), len) };
            let copy_ok = dst.iter().enumerate().all(|(i, &v)| {
                if (at..at + len).contains(&i) {
                    src.get(i - at + from) == Some(&v)
                } else {
                    v == 0xee
                }
            });
            if !set_ok || !copy_ok {
                return false;
            }
        }
    }
    true
}
