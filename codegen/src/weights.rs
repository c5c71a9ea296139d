//! The weight blob: every constant a kernel reads, converted to its storage
//! format (fp16 convolution weights; f32 biases, element-wise constants and
//! the input lookup table; i32 index tables) and packed with 64-byte alignment.

use std::collections::HashMap;

use half::f16;

use cgi_stereo_runtime as rt;

use crate::ir::{Graph, TensorId};

/// Storage format of one blob entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    /// fp16.
    F16,
    /// f32.
    F32,
    /// i32.
    I32,
}

impl Format {
    /// Bytes per element.
    pub fn bytes(self) -> usize {
        match self {
            Format::F16 => 2,
            Format::F32 | Format::I32 => 4,
        }
    }

    /// Rust element type in generated code.
    pub fn rust(self) -> &'static str {
        match self {
            Format::F16 => "rt::f16",
            Format::F32 => "f32",
            Format::I32 => "i32",
        }
    }
}

/// One blob entry.
#[derive(Debug, Clone)]
pub struct Entry {
    /// Name (the ONNX tensor it comes from, or what it is).
    pub name: String,
    /// Format.
    pub format: Format,
    /// Values (exact for i32 tables below 2^24).
    pub values: Vec<f64>,
    /// Byte offset in the blob.
    pub offset: usize,
    /// A table the generator computed (not a model parameter).
    pub table: bool,
    /// Model parameters it holds (fewer than its elements when a re-layout
    /// pads with zeros).
    pub params: usize,
}

impl Entry {
    /// Elements.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }
}

/// fp16 conversion problems of one weight tensor.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Fp16Issue {
    /// Tensor name.
    pub name: String,
    /// Values above the fp16 range (become infinite).
    pub overflow: usize,
    /// Non-zero values that become zero.
    pub flushed: usize,
    /// Values that become subnormal (lose relative precision).
    pub subnormal: usize,
}

/// All blob entries, deduplicated by source tensor and format.
#[derive(Debug, Default, Clone)]
pub struct Weights {
    /// Entries in blob order.
    pub entries: Vec<Entry>,
    index: HashMap<Key, usize>,
    size: usize,
}

/// What an entry is indexed by: its source tensor, format and layout.
type Key = (TensorId, Format, Arrangement);

/// How an entry's values are laid out from its source tensor's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Arrangement {
    /// As in the model.
    Plain,
    /// Each value repeated this many times in a row.
    Repeated(usize),
    /// A convolution's weights, blocked.
    Conv(ConvBlocking),
}

/// The geometry a convolution's weights are re-laid out for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ConvBlocking {
    /// Channel groups.
    pub groups: usize,
    /// Input channels per group.
    pub cin_g: usize,
    /// Output channels per group.
    pub cout_g: usize,
    /// Kernel elements (`kd * kh * kw`).
    pub ksize: usize,
    /// ONNX ConvTranspose layout (`[c_in, c_out / groups, k..]`).
    pub transposed: bool,
    /// Transformed for Winograd's minimal filtering ([`Weights::conv_winograd`]).
    pub winograd: bool,
    /// A transposed convolution's weights re-laid out for the ordinary
    /// convolution to its phases ([`Weights::conv_relaid`]).
    pub phases: bool,
}

/// ONNX convolution weights (`[c_out, c_in / groups, taps..]`, or for a
/// transposed convolution `[c_in, c_out / groups, taps..]`) in the runtime's
/// blocked order: each tap's weights of a channel block contiguous.
fn blocked(onnx: &[f64], b: ConvBlocking) -> Vec<f64> {
    let ConvBlocking { groups, cin_g, cout_g, ksize, transposed, .. } = b;
    let mut values = vec![0.0; rt::conv::blocked_len(groups, cin_g, cout_g, ksize)];
    for gi in 0..groups {
        for oc in 0..cout_g {
            for ci in 0..cin_g {
                for tap in 0..ksize {
                    let src = if transposed {
                        ((gi * cin_g + ci) * cout_g + oc) * ksize + tap
                    } else {
                        ((gi * cout_g + oc) * cin_g + ci) * ksize + tap
                    };
                    let (start, nb) = rt::conv::blocked_start(gi, oc, cin_g, cout_g, ksize);
                    let dst = start + (ci * ksize + tap) * nb + oc % rt::conv::OC_BLOCK;
                    if let (Some(d), Some(v)) = (values.get_mut(dst), onnx.get(src)) {
                        *d = *v;
                    }
                }
            }
        }
    }
    values
}

/// Blob alignment of every entry (bytes).
pub const ALIGN: usize = 64;

impl Weights {
    /// The entry for constant tensor `t` in `format`, added on first use.
    pub fn tensor(&mut self, g: &Graph, t: TensorId, format: Format) -> usize {
        self.repeated(g, t, format, 1)
    }

    /// The entry for constant tensor `t` in `format` with each value
    /// repeated `times` times in a row (a bias shared by a channel's phases),
    /// added on first use.
    pub fn repeated(&mut self, g: &Graph, t: TensorId, format: Format, times: usize) -> usize {
        let arrangement = if times == 1 { Arrangement::Plain } else { Arrangement::Repeated(times) };
        if let Some(i) = self.index.get(&(t, format, arrangement)) {
            return *i;
        }
        let values: Vec<f64> = g.value(t).map(|v| v.as_f64()).unwrap_or_default();
        // A zero bias a fusion added for a convolution without one is no parameter.
        let made = g.tensor(t).name.ends_with(crate::passes::ZERO_BIAS);
        let params = if made { 0 } else { values.len() };
        let values = values.iter().flat_map(|v| std::iter::repeat_n(*v, times)).collect();
        self.add(g, (t, format, arrangement), values, params)
    }

    /// The entry for the weights `t` of a convolution, re-laid out in the
    /// runtime's [`Blocked`](cgi_stereo_runtime::conv::WeightLayout::Blocked)
    /// order, added on first use.
    pub fn conv_blocked(&mut self, g: &Graph, t: TensorId, format: Format, b: ConvBlocking) -> usize {
        self.conv_relaid(g, t, format, b, <[f64]>::to_vec)
    }

    /// The entry for the weights `t`, mapped by `relayout` from their ONNX
    /// values to the ONNX-ordered weights of convolution `b` (a transposed
    /// convolution's to those of the ordinary convolution to its phases,
    /// `b.phases`), then blocked as [`Self::conv_blocked`] blocks them, added
    /// on first use.
    pub fn conv_relaid(
        &mut self,
        g: &Graph,
        t: TensorId,
        format: Format,
        b: ConvBlocking,
        relayout: impl FnOnce(&[f64]) -> Vec<f64>,
    ) -> usize {
        if let Some(i) = self.index.get(&(t, format, Arrangement::Conv(b))) {
            return *i;
        }
        let onnx = g.value(t).map(|v| v.as_f64()).unwrap_or_default();
        let values = blocked(&relayout(&onnx), b);
        self.add(g, (t, format, Arrangement::Conv(b)), values, onnx.len())
    }

    /// The entry for the 3x3 weights `t` (`[c_out, c_in, 3, 3]`, or `[c_out,
    /// c_in, kd, 3, 3]` in 3D) of a convolution computed by F(2x2, 3x3) or
    /// F(4x4, 3x3) (as `k.tile` says), or the 5x5 ones (`[c_out, c_in, 5, 5]` or `[c_out, c_in, 1, 5, 5]`) of one
    /// computed by F(2x2, 5x5), added on first use: each `r x r` kernel `g`
    /// transformed to `G g G^T` (in f64, rounded once to `format`), laid out
    /// as [`cgi_stereo_runtime::conv::winograd`] reads it: the blocked layout
    /// with the `P` = 16 (36) transformed positions of the 4x4 (6x6) tile as
    /// kernel positions,
    /// position major (`[P][kd][c_in][nb]` per block of `nb` output
    /// channels).
    pub fn conv_winograd(&mut self, g: &Graph, t: TensorId, format: Format, k: &rt::conv::winograd::Winograd) -> usize {
        self.winograd_relaid(g, t, format, k, false, <[f64]>::to_vec)
    }

    /// [`Self::conv_winograd`] of the 2x2 (`[kd, 2, 2]`) convolution `k` to
    /// the phases of transposed convolution `t`, whose ONNX-ordered weights
    /// `relayout` makes of `t`'s (see [`Self::conv_relaid`]): F(2x2, 2x2),
    /// `P` = 9.
    pub fn phases_winograd(
        &mut self,
        g: &Graph,
        t: TensorId,
        format: Format,
        k: &rt::conv::winograd::Winograd,
        relayout: impl FnOnce(&[f64]) -> Vec<f64>,
    ) -> usize {
        self.winograd_relaid(g, t, format, k, true, relayout)
    }

    fn winograd_relaid(
        &mut self,
        g: &Graph,
        t: TensorId,
        format: Format,
        k: &rt::conv::winograd::Winograd,
        phases: bool,
        relayout: impl FnOnce(&[f64]) -> Vec<f64>,
    ) -> usize {
        let (c_in, c_out, kd, taps) = (k.conv.c_in, k.conv.c_out, k.conv.kernel[0], k.taps());
        let b = ConvBlocking {
            groups: 1,
            cin_g: taps,
            cout_g: c_out,
            ksize: k.positions(),
            transposed: false,
            winograd: true,
            phases,
        };
        if let Some(i) = self.index.get(&(t, format, Arrangement::Conv(b))) {
            return *i;
        }
        /// `G` of F(2x2, 3x3).
        const G: [&[f64]; 4] = [&[1.0, 0.0, 0.0], &[0.5, 0.5, 0.5], &[0.5, -0.5, 0.5], &[0.0, 0.0, 1.0]];
        /// `G` of F(2x2, 5x5): rows `s_p (1, p, p^2, p^3, p^4)` for the
        /// points 0, 1, -1, 2, -2, then the point at infinity.
        const G5: [&[f64]; 6] = [
            &[0.25, 0.0, 0.0, 0.0, 0.0],
            &[-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
            &[-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
            &[1.0 / 24.0, 2.0 / 24.0, 4.0 / 24.0, 8.0 / 24.0, 16.0 / 24.0],
            &[1.0 / 24.0, -2.0 / 24.0, 4.0 / 24.0, -8.0 / 24.0, 16.0 / 24.0],
            &[0.0, 0.0, 0.0, 0.0, 1.0],
        ];
        /// `G` of F(4x4, 3x3): the rows `s_p (1, p, p^2)` of the same points.
        const G4: [&[f64]; 6] = [
            &[0.25, 0.0, 0.0],
            &[-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
            &[-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
            &[1.0 / 24.0, 2.0 / 24.0, 4.0 / 24.0],
            &[1.0 / 24.0, -2.0 / 24.0, 4.0 / 24.0],
            &[0.0, 0.0, 1.0],
        ];
        /// `G` of F(2x2, 2x2): the points 0, 1 and infinity.
        const G2: [&[f64]; 3] = [&[1.0, 0.0], &[1.0, 1.0], &[0.0, 1.0]];
        let (gm, r): (&[&[f64]], usize) = match (k.conv.kernel[1], k.tile) {
            (2, _) => (&G2, 2),
            (5, _) => (&G5, 5),
            (_, 4) => (&G4, 3),
            _ => (&G, 3),
        };
        let given = g.value(t).map(|v| v.as_f64()).unwrap_or_default();
        let params = given.len();
        let onnx = relayout(&given);
        let mut values = vec![0.0; k.w_len()];
        for oc in 0..c_out {
            let (start, nb) = rt::conv::blocked_start(0, oc, taps, c_out, k.positions());
            for ci in 0..c_in {
                for kz in 0..kd {
                    let at = ((oc * c_in + ci) * kd + kz) * r * r;
                    let gk = onnx.get(at..at + r * r).unwrap_or_default();
                    for (e, (gi, gj)) in gm.iter().flat_map(|gi| gm.iter().map(move |gj| (gi, gj))).enumerate() {
                        let u: f64 = gk.iter().enumerate().map(|(kl, v)| gi[kl / r] * v * gj[kl % r]).sum();
                        let dst = start + (e * taps + kz * c_in + ci) * nb + oc % rt::conv::OC_BLOCK;
                        if let Some(d) = values.get_mut(dst) {
                            *d = u;
                        }
                    }
                }
            }
        }
        self.add(g, (t, format, Arrangement::Conv(b)), values, params)
    }

    /// A new entry for the values of tensor `t` (in the layout `key` names),
    /// indexed by `key`. A tensor stored in several layouts counts its
    /// `params` on its first entry only.
    fn add(&mut self, g: &Graph, key: Key, values: Vec<f64>, params: usize) -> usize {
        let params = if self.index.keys().any(|k| k.0 == key.0) { 0 } else { params };
        let i = self.push(g.tensor(key.0).name.clone(), key.1, values, false, params);
        self.index.insert(key, i);
        i
    }

    /// A new entry for a table computed by the generator (lookup or index table).
    pub fn table(&mut self, name: String, format: Format, values: Vec<f64>) -> usize {
        self.push(name, format, values, true, 0)
    }

    fn push(&mut self, name: String, format: Format, values: Vec<f64>, table: bool, params: usize) -> usize {
        let offset = self.size;
        self.size = (offset + values.len() * format.bytes()).next_multiple_of(ALIGN);
        self.entries.push(Entry { name, format, values, offset, table, params });
        self.entries.len() - 1
    }

    /// Blob size in bytes (a multiple of [`ALIGN`]).
    pub fn size(&self) -> usize {
        self.size
    }

    /// Model parameters stored (each used constant once; generator tables excluded).
    pub fn params(&self) -> usize {
        self.entries.iter().map(|e| e.params).sum()
    }

    /// The packed little-endian blob.
    pub fn pack(&self) -> Vec<u8> {
        let mut blob = vec![0u8; self.size];
        for e in &self.entries {
            let mut at = e.offset;
            for v in &e.values {
                let w = e.format.bytes();
                let dst = &mut blob[at..at + w];
                match e.format {
                    // Values are f32 (ONNX data, f32 folding): one rounding f32 -> f16, the
                    // same in software and in hardware (F16C, FEAT_FP16). f64 -> f16
                    // is not: F16C goes through f32, so it rounds twice.
                    Format::F16 => dst.copy_from_slice(&f16::from_f32(*v as f32).to_le_bytes()),
                    Format::F32 => dst.copy_from_slice(&(*v as f32).to_le_bytes()),
                    Format::I32 => dst.copy_from_slice(&(*v as i32).to_le_bytes()),
                }
                at += w;
            }
        }
        blob
    }

    /// Entries (model parameters) holding NaN or infinite values: `(name, NaNs, infinities)`.
    pub fn non_finite(&self) -> Vec<(String, usize, usize)> {
        self.entries
            .iter()
            .filter(|e| !e.table)
            .filter_map(|e| {
                let nan = e.values.iter().filter(|v| v.is_nan()).count();
                let inf = e.values.iter().filter(|v| v.is_infinite()).count();
                (nan + inf > 0).then(|| (e.name.clone(), nan, inf))
            })
            .collect()
    }

    /// Every fp16 entry with values that overflow, flush to zero or become subnormal.
    pub fn fp16_issues(&self) -> Vec<Fp16Issue> {
        self.entries
            .iter()
            .filter(|e| e.format == Format::F16)
            .filter_map(|e| {
                let mut issue = Fp16Issue { name: e.name.clone(), overflow: 0, flushed: 0, subnormal: 0 };
                for v in &e.values {
                    let h = f16::from_f32(*v as f32);
                    if h.is_infinite() && v.is_finite() {
                        issue.overflow += 1;
                    } else if h == f16::ZERO && *v != 0.0 {
                        issue.flushed += 1;
                    } else if h != f16::ZERO && !h.is_normal() && h.is_finite() {
                        issue.subnormal += 1;
                    }
                }
                (issue.overflow + issue.flushed + issue.subnormal > 0).then_some(issue)
            })
            .collect()
    }
}
