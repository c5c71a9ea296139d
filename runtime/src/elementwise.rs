//! Element-wise unary and broadcasting binary operations.

use core::num::NonZeroUsize;

use crate::conv::Activation;
use crate::element::{narrow_slice, widen_slice};
use crate::error::ensure;
use crate::parallel::{split_units, Parallel, Sequential};
use crate::shape::{self, Shape, MAX_RANK};
use crate::{Element, Error};

/// A binary operation, computed in f32.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinaryOp {
    /// `a + b`
    Add,
    /// `a - b`
    Sub,
    /// `a * b`
    Mul,
    /// `a / b` (IEEE: x/0 is ±inf or NaN, never a trap)
    Div,
    /// `max(a, b)`
    Max,
    /// `min(a, b)`
    Min,
    /// `a ^ b`
    Pow,
    /// `a == b` as 1 / 0
    Equal,
    /// `a < b` as 1 / 0
    Less,
    /// `a > b` as 1 / 0
    Greater,
    /// `a <= b` as 1 / 0
    LessOrEqual,
    /// `a >= b` as 1 / 0
    GreaterOrEqual,
}

impl BinaryOp {
    /// Apply to one pair.
    #[inline(always)]
    pub fn apply(self, a: f32, b: f32) -> f32 {
        match self {
            BinaryOp::Add => a + b,
            BinaryOp::Sub => a - b,
            BinaryOp::Mul => a * b,
            BinaryOp::Div => a / b,
            BinaryOp::Max => a.max(b),
            BinaryOp::Min => a.min(b),
            BinaryOp::Pow => libm::powf(a, b),
            BinaryOp::Equal => (a == b) as u8 as f32,
            BinaryOp::Less => (a < b) as u8 as f32,
            BinaryOp::Greater => (a > b) as u8 as f32,
            BinaryOp::LessOrEqual => (a <= b) as u8 as f32,
            BinaryOp::GreaterOrEqual => (a >= b) as u8 as f32,
        }
    }
}

/// `y = op(a, b)` with numpy broadcasting: every axis of `a` and `b` is either
/// the output's size or 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Binary {
    /// The operation.
    pub op: BinaryOp,
    /// Output shape.
    pub out: Shape,
    /// Shape of `a`.
    pub a: Shape,
    /// Shape of `b`.
    pub b: Shape,
}

const fn broadcasts(x: &Shape, out: &Shape) -> bool {
    let mut i = 0;
    while i < MAX_RANK {
        if x[i] != out[i] && x[i] != 1 {
            return false;
        }
        i += 1;
    }
    true
}

impl Binary {
    /// True when the shapes broadcast and the slice lengths match.
    pub const fn check(&self, a_len: usize, b_len: usize, y_len: usize) -> bool {
        broadcasts(&self.a, &self.out)
            && broadcasts(&self.b, &self.out)
            && a_len == shape::numel(&self.a)
            && b_len == shape::numel(&self.b)
            && y_len == shape::numel(&self.out)
    }
}

/// Strides of `x` read as `out`-shaped (0 on broadcast axes).
fn broadcast_strides(x: &Shape, out: &Shape) -> [isize; MAX_RANK] {
    let st = shape::strides(x);
    let mut r = [0isize; MAX_RANK];
    for i in 0..MAX_RANK {
        r[i] = if x[i] == out[i] && x[i] != 1 { st[i] as isize } else { 0 };
    }
    r
}

/// Broadcasting binary operation.
pub fn binary<A: Element, B: Element, O: Element>(p: &Binary, a: &[A], b: &[B], y: &mut [O]) -> Result<(), Error> {
    binary_par(&Sequential, p, a, b, y)
}

/// [`binary`] split over `par`'s tasks: by output rows (last axis) where an
/// operand is broadcast, by runs of elements where none is; each element is
/// computed alike for any split.
pub fn binary_par<Q: Parallel + ?Sized, A: Element, B: Element, O: Element>(
    par: &Q,
    p: &Binary,
    a: &[A],
    b: &[B],
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(a.len(), b.len(), y.len()), "binary")?;
    // Non-zero so the row split provably cannot panic (an empty output has
    // nothing to compute).
    let Some(inner) = NonZeroUsize::new(p.out[MAX_RANK - 1]) else { return Ok(()) };
    // Without broadcasting every element stands alone: split anywhere (the
    // generator gives such an operation one axis, so a row split would not
    // split it at all).
    let flat = p.a == p.out && p.b == p.out;
    let unit = if flat { FLAT_UNIT } else { inner };
    split_units(par, y, unit, |first, part| {
        let (a, b) = if flat {
            let at = first * FLAT_UNIT.get();
            (a.get(at..).unwrap_or_default(), b.get(at..).unwrap_or_default())
        } else {
            (a, b)
        };
        binary_part(p, a, b, (!flat).then_some((first, inner)), part)
    })
}

/// Elements per unit of a split of an operation without broadcasting.
const FLAT_UNIT: NonZeroUsize = NonZeroUsize::new(256).unwrap();

/// Output rows `first..` (of `inner` elements) of a checked `p` into `y`, or
/// with `None` the elements of `y` from those of `a` and `b` with no
/// broadcasting. One loop per common operator, so that the operator is not
/// matched per element and the loops vectorise; the rest share the generic
/// loop.
fn binary_part<A: Element, B: Element, O: Element>(
    p: &Binary,
    a: &[A],
    b: &[B],
    rows: Option<(usize, NonZeroUsize)>,
    y: &mut [O],
) -> Result<(), Error> {
    let Some((first, inner)) = rows else {
        match p.op {
            BinaryOp::Add => same_shape(a, b, y, |x, z| x + z),
            BinaryOp::Sub => same_shape(a, b, y, |x, z| x - z),
            BinaryOp::Mul => same_shape(a, b, y, |x, z| x * z),
            BinaryOp::Div => same_shape(a, b, y, |x, z| x / z),
            op => same_shape(a, b, y, |x, z| op.apply(x, z)),
        }
        return Ok(());
    };
    match p.op {
        BinaryOp::Add => binary_rows(p, a, b, (first, inner), y, |x, z| x + z),
        BinaryOp::Sub => binary_rows(p, a, b, (first, inner), y, |x, z| x - z),
        BinaryOp::Mul => binary_rows(p, a, b, (first, inner), y, |x, z| x * z),
        BinaryOp::Div => binary_rows(p, a, b, (first, inner), y, |x, z| x / z),
        op => binary_rows(p, a, b, (first, inner), y, |x, z| op.apply(x, z)),
    }
}

/// Elements that [`same_shape`] widens, computes and narrows at a time.
const CHUNK: usize = 256;

/// `y = f(a, b)` element by element (`y`'s length; `a` and `b` are at least
/// as long), in chunks converted by [`widen_slice`] and [`narrow_slice`]
/// (vector conversions where the target has them; the same values as
/// converting each element).
#[inline(always)]
fn same_shape<A: Element, B: Element, O: Element>(a: &[A], b: &[B], y: &mut [O], f: impl Fn(f32, f32) -> f32) {
    let (mut fa, mut fb) = ([0f32; CHUNK], [0f32; CHUNK]);
    for ((d, x), z) in y.chunks_mut(CHUNK).zip(a.chunks(CHUNK)).zip(b.chunks(CHUNK)) {
        widen_slice(x, &mut fa);
        widen_slice(z, &mut fb);
        for (u, v) in fa.iter_mut().zip(&fb) {
            *u = f(*u, *v);
        }
        narrow_slice(&fa, d);
    }
}

/// Output rows `first..` of a checked `p`, `inner` (its last axis) elements
/// each (as many as `y` holds whole).
#[inline(always)]
fn binary_rows<A: Element, B: Element, O: Element>(
    p: &Binary,
    a: &[A],
    b: &[B],
    (first, inner): (usize, NonZeroUsize),
    y: &mut [O],
    f: impl Fn(f32, f32) -> f32,
) -> Result<(), Error> {
    let sa = broadcast_strides(&p.a, &p.out);
    let sb = broadcast_strides(&p.b, &p.out);
    let inner = inner.get();
    let (ia, ib) = (sa[MAX_RANK - 1] as usize, sb[MAX_RANK - 1] as usize);
    let mut idx = shape::row_index(first, &p.out);
    for row in y.chunks_exact_mut(inner) {
        let oa = shape::offset(&idx, &sa) as usize;
        let ob = shape::offset(&idx, &sb) as usize;
        let ra = a.get(oa..oa + if ia == 1 { inner } else { 1 }).ok_or(Error::Shape { kernel: "binary" })?;
        let rb = b.get(ob..ob + if ib == 1 { inner } else { 1 }).ok_or(Error::Shape { kernel: "binary" })?;
        match (ia, ib) {
            (1, 1) => same_shape(ra, rb, row, &f),
            (1, _) => {
                let z = rb.first().map_or(0.0, |v| v.to_f32());
                for (d, x) in row.iter_mut().zip(ra) {
                    *d = O::from_f32(f(x.to_f32(), z));
                }
            }
            (_, 1) => {
                let x = ra.first().map_or(0.0, |v| v.to_f32());
                for (d, z) in row.iter_mut().zip(rb) {
                    *d = O::from_f32(f(x, z.to_f32()));
                }
            }
            _ => {
                let v = f(ra.first().map_or(0.0, |v| v.to_f32()), rb.first().map_or(0.0, |v| v.to_f32()));
                row.iter_mut().for_each(|d| *d = O::from_f32(v));
            }
        }
        if !shape::next_outer(&mut idx, &p.out) {
            return Ok(());
        }
    }
    Ok(())
}

/// `y = cond ? a : b` with numpy broadcasting of all three (ONNX Where).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Select {
    /// Output shape.
    pub out: Shape,
    /// Shape of the condition.
    pub cond: Shape,
    /// Shape of `a`.
    pub a: Shape,
    /// Shape of `b`.
    pub b: Shape,
}

impl Select {
    /// True when the shapes broadcast and the lengths match.
    pub const fn check(&self, c_len: usize, a_len: usize, b_len: usize, y_len: usize) -> bool {
        broadcasts(&self.cond, &self.out)
            && broadcasts(&self.a, &self.out)
            && broadcasts(&self.b, &self.out)
            && c_len == shape::numel(&self.cond)
            && a_len == shape::numel(&self.a)
            && b_len == shape::numel(&self.b)
            && y_len == shape::numel(&self.out)
    }
}

/// Broadcasting select; a non-zero condition picks `a`.
pub fn select<C: Element, A: Element, B: Element, O: Element>(
    p: &Select,
    cond: &[C],
    a: &[A],
    b: &[B],
    y: &mut [O],
) -> Result<(), Error> {
    ensure(p.check(cond.len(), a.len(), b.len(), y.len()), "select")?;
    let (sc, sa, sb) =
        (broadcast_strides(&p.cond, &p.out), broadcast_strides(&p.a, &p.out), broadcast_strides(&p.b, &p.out));
    let bad = Error::Shape { kernel: "select" };
    let mut idx = [0usize; MAX_RANK];
    for d in y.iter_mut() {
        let c = cond.get(shape::offset(&idx, &sc) as usize).ok_or(bad)?.to_f32();
        let v = if c != 0.0 {
            a.get(shape::offset(&idx, &sa) as usize).ok_or(bad)?.to_f32()
        } else {
            b.get(shape::offset(&idx, &sb) as usize).ok_or(bad)?.to_f32()
        };
        *d = O::from_f32(v);
        // Advance the full multi-index (inner axis included).
        let mut axis = MAX_RANK;
        while axis > 0 {
            axis -= 1;
            idx[axis] += 1;
            if idx[axis] < p.out[axis] {
                break;
            }
            idx[axis] = 0;
        }
    }
    Ok(())
}

/// A unary operation, computed in f32.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UnaryOp {
    /// Identity: a pure type conversion (ONNX Cast, Identity).
    Cast,
    /// One of the epilogue activations.
    Act(Activation),
    /// `-x`
    Neg,
    /// `|x|`
    Abs,
    /// `e^x`
    Exp,
    /// `ln x`
    Log,
    /// `sqrt x`
    Sqrt,
    /// `1 / x`
    Reciprocal,
    /// `tanh x`
    Tanh,
    /// `floor x`
    Floor,
    /// `ceil x`
    Ceil,
    /// Round to the nearest fp16 value (ONNX Cast to FLOAT16 in an f32 tensor).
    RoundF16,
    /// Logical not of a 1 / 0 value.
    Not,
}

impl UnaryOp {
    /// Apply to one value.
    #[inline(always)]
    pub fn apply(self, v: f32) -> f32 {
        match self {
            UnaryOp::Cast => v,
            UnaryOp::Act(a) => a.apply(v),
            UnaryOp::Neg => -v,
            UnaryOp::Abs => v.abs(),
            UnaryOp::Exp => crate::exp::expf(v),
            UnaryOp::Log => libm::logf(v),
            UnaryOp::Sqrt => libm::sqrtf(v),
            UnaryOp::Reciprocal => 1.0 / v,
            UnaryOp::Tanh => libm::tanhf(v),
            UnaryOp::Floor => libm::floorf(v),
            UnaryOp::Ceil => libm::ceilf(v),
            UnaryOp::RoundF16 => half::f16::from_f32(v).to_f32(),
            UnaryOp::Not => (v == 0.0) as u8 as f32,
        }
    }
}

/// `y[i] = op(x[i])` over `len` elements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unary {
    /// The operation.
    pub op: UnaryOp,
    /// Number of elements.
    pub len: usize,
}

impl Unary {
    /// True when both slices have `len` elements.
    pub const fn check(&self, x_len: usize, y_len: usize) -> bool {
        x_len == self.len && y_len == self.len
    }
}

/// Element-wise unary operation (also the type conversion of Cast).
pub fn unary<I: Element, O: Element>(p: &Unary, x: &[I], y: &mut [O]) -> Result<(), Error> {
    ensure(p.check(x.len(), y.len()), "unary")?;
    for (d, s) in y.iter_mut().zip(x) {
        *d = O::from_f32(p.op.apply(s.to_f32()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec;

    use super::*;
    use crate::testutil::{to_f16, values};
    use half::f16;

    #[test]
    fn broadcasting_matches_explicit_indexing() {
        // a: [2, 1, 4], b: [1, 3, 1] -> [2, 3, 4]
        let p = Binary {
            op: BinaryOp::Sub,
            out: [1, 1, 1, 1, 2, 3, 4],
            a: [1, 1, 1, 1, 2, 1, 4],
            b: [1, 1, 1, 1, 1, 3, 1],
        };
        let a = to_f16(&values(1, 8));
        let b = values(2, 3);
        let mut y = vec![0f32; 24];
        binary(&p, &a, &b, &mut y).unwrap();
        for i in 0..2 {
            for j in 0..3 {
                for k in 0..4 {
                    let want = a[i * 4 + k].to_f32() - b[j];
                    assert_eq!(y[(i * 3 + j) * 4 + k], want);
                }
            }
        }
    }

    /// Split over 2 to 7 tasks (run last to first), with rows of several
    /// outer axes and both operands broadcast, the output is the sequential
    /// one: each task starts its rows at the right multi-index.
    #[test]
    fn a_split_over_tasks_gives_the_sequential_output() {
        // a: [2, 1, 5, 7], b: [1, 3, 1, 7] -> [2, 3, 5, 7]: 30 rows of 7.
        let p = Binary {
            op: BinaryOp::Mul,
            out: [1, 1, 1, 2, 3, 5, 7],
            a: [1, 1, 1, 2, 1, 5, 7],
            b: [1, 1, 1, 1, 3, 1, 7],
        };
        let (a, b) = (to_f16(&values(3, 70)), values(4, 21));
        let mut want = vec![f16::ZERO; 210];
        binary(&p, &a, &b, &mut want).unwrap();
        for (i, w) in want.iter().enumerate() {
            let (j, k, l, m) = (i / 105, i / 35 % 3, i / 7 % 5, i % 7);
            assert_eq!(w.to_f32(), f16::from_f32(a[(j * 5 + l) * 7 + m].to_f32() * b[k * 7 + m]).to_f32());
        }
        for tasks in 2..8 {
            let mut y = vec![f16::ZERO; 210];
            binary_par(&crate::testutil::Backwards(tasks), &p, &a, &b, &mut y).unwrap();
            assert_eq!(y, want, "{tasks} tasks");
        }
        // Without broadcasting, one axis of 1000 (split inside the row).
        let p = Binary {
            op: BinaryOp::Sub,
            out: [1, 1, 1, 1, 1, 1, 1000],
            a: [1, 1, 1, 1, 1, 1, 1000],
            b: [1, 1, 1, 1, 1, 1, 1000],
        };
        let (a, b) = (values(5, 1000), to_f16(&values(6, 1000)));
        for tasks in 1..5 {
            let mut y = vec![0f32; 1000];
            binary_par(&crate::testutil::Backwards(tasks), &p, &a, &b, &mut y).unwrap();
            assert!(y.iter().enumerate().all(|(i, v)| *v == a[i] - b[i].to_f32()), "{tasks} tasks");
        }
    }

    #[test]
    fn scalar_operands_on_both_sides() {
        let p = Binary { op: BinaryOp::Div, out: [1, 1, 1, 1, 1, 2, 3], a: [1; 7], b: [1, 1, 1, 1, 1, 2, 3] };
        let a = [2.0f32];
        let b = to_f16(&[1.0, 2.0, 4.0, 8.0, 0.5, -1.0]);
        let mut y = vec![f16::ZERO; 6];
        binary(&p, &a, &b, &mut y).unwrap();
        let got: std::vec::Vec<f32> = y.iter().map(|v| v.to_f32()).collect();
        assert_eq!(got, [2.0, 1.0, 0.5, 0.25, 4.0, -2.0]);
        let p2 = Binary { op: BinaryOp::Max, out: [1; 7], a: [1; 7], b: [1; 7] };
        let mut y = [0f32];
        binary(&p2, &[3.0f32], &[5.0f32], &mut y).unwrap();
        assert_eq!(y, [5.0]);
    }

    #[test]
    fn bad_broadcast_is_an_error() {
        let p = Binary { op: BinaryOp::Add, out: [1, 1, 1, 1, 1, 2, 3], a: [1, 1, 1, 1, 1, 2, 2], b: [1; 7] };
        let mut y = [0f32; 6];
        assert!(binary(&p, &[0f32; 4], &[0f32], &mut y).is_err());
    }

    #[test]
    fn select_broadcasts_condition_and_values() {
        // cond [2, 1], a [1, 3], b scalar -> [2, 3]
        let p = Select { out: [1, 1, 1, 1, 1, 2, 3], cond: [1, 1, 1, 1, 1, 2, 1], a: [1, 1, 1, 1, 1, 1, 3], b: [1; 7] };
        let mut y = [0f32; 6];
        select(&p, &[1i64, 0], &[1.0f32, 2.0, 3.0], &[-1.0f32], &mut y).unwrap();
        assert_eq!(y, [1.0, 2.0, 3.0, -1.0, -1.0, -1.0]);
    }

    #[test]
    fn unary_ops_and_cast() {
        let x: [i64; 3] = [0, 7, 46];
        let mut y = [f16::ZERO; 3];
        unary(&Unary { op: UnaryOp::Cast, len: 3 }, &x, &mut y).unwrap();
        assert_eq!(y.map(|v| v.to_f32()), [0.0, 7.0, 46.0]);
        let mut z = [0f32; 3];
        unary(&Unary { op: UnaryOp::Sqrt, len: 3 }, &[4.0f32, 9.0, 2.25], &mut z).unwrap();
        assert_eq!(z, [2.0, 3.0, 1.5]);
    }
}
