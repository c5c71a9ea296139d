//! The plan as a table (for `inspect` and the generated file's doc comment)
//! and the one-line `totals:` summary.

use std::fmt::Write;

use crate::compile::Compiled;
use crate::lower::Operand;

/// One row per step.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Row {
    /// Step index.
    pub step: usize,
    /// ONNX node.
    pub node: String,
    /// ONNX operator.
    pub op: String,
    /// Runtime kernel.
    pub kernel: String,
    /// Output tensor (first output).
    pub output: String,
    /// Its shape.
    pub shape: String,
    /// Its storage type.
    pub dtype: String,
    /// Multiply-accumulates.
    pub macs: u64,
    /// Weight elements the step reads.
    pub params: usize,
    /// Arena offset of the output (`-` = caller's buffer).
    pub offset: String,
    /// Output bytes.
    pub bytes: usize,
    /// Arena bytes live during the step (aligned; the largest is the lower bound).
    pub live_bytes: usize,
}

/// Aligned arena bytes live at `step`.
fn live_bytes(c: &Compiled, step: usize) -> usize {
    let live = c.buffers.requests.iter().filter(|r| r.first <= step && step <= r.last);
    live.map(|r| r.size.next_multiple_of(crate::plan::ALIGN)).sum()
}

/// Rows of the plan.
pub fn rows(c: &Compiled) -> Vec<Row> {
    let p = &c.program;
    p.steps
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let out = s.outputs.first().copied().unwrap_or(0);
            let t = &p.tensors[out];
            let storage = t.storage;
            let params = s
                .inputs
                .iter()
                .filter_map(|o| match o {
                    Operand::Weight(w) if !p.weights.entries[*w].table => Some(p.weights.entries[*w].len()),
                    _ => None,
                })
                .sum();
            Row {
                step: i,
                node: s.node.clone(),
                op: s.op_type.clone(),
                kernel: s.kernel.name().to_string(),
                output: t.name.clone(),
                shape: format!("{:?}", t.shape),
                dtype: storage.map_or("-".into(), |s| format!("{s:?}").to_lowercase()),
                macs: s.macs,
                params,
                offset: c.offsets[out].map_or("-".into(), |o| o.to_string()),
                bytes: t.numel() * storage.map_or(0, |s| s.bytes()),
                live_bytes: live_bytes(c, i),
            }
        })
        .collect()
}

/// The plan as an aligned text table, one line per step.
pub fn table(c: &Compiled) -> String {
    let rows = rows(c);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>4}  {:<44} {:<18} {:<14} {:<22} {:<4} {:>12} {:>9} {:>10} {:>10} {:>10}",
        "step", "node", "op", "kernel", "shape", "type", "MACs", "params", "offset", "bytes", "live"
    );
    for r in rows {
        let node: String =
            if r.node.chars().count() > 44 { r.node.chars().take(43).chain(['…']).collect() } else { r.node.clone() };
        let _ = writeln!(
            s,
            "{:>4}  {:<44} {:<18} {:<14} {:<22} {:<4} {:>12} {:>9} {:>10} {:>10} {:>10}",
            r.step, node, r.op, r.kernel, r.shape, r.dtype, r.macs, r.params, r.offset, r.bytes, r.live_bytes
        );
    }
    s
}

/// `totals: macs=<int> params=<int> weight_bytes=<int> arena_bytes=<int> arena_lower_bound_bytes=<int> arena_naive_bytes=<int>`
pub fn totals(c: &Compiled) -> String {
    format!(
        "totals: macs={} params={} weight_bytes={} arena_bytes={} arena_lower_bound_bytes={} arena_naive_bytes={}",
        c.macs(),
        c.program.weights.params(),
        c.program.weights.size(),
        c.plan.arena_bytes,
        c.lower_bound,
        c.naive
    )
}

/// fp16 conversion problems of weights, one line each (empty when none).
pub fn fp16_report(c: &Compiled) -> String {
    let mut s = String::new();
    for i in &c.fp16_issues {
        let _ = writeln!(
            s,
            "fp16: weight '{}': {} overflow, {} flushed to zero, {} subnormal",
            i.name, i.overflow, i.flushed, i.subnormal
        );
    }
    s
}

/// `peak: step=<i> node=<name> live_bytes=<int> largest=<tensor>:<bytes>,...`: the
/// step where the most arena bytes are live (the schedule's lower bound) and
/// the largest tensors live there, to show what bounds the arena.
pub fn peak(c: &Compiled) -> String {
    let reqs = &c.buffers.requests;
    let steps = c.program.steps.len();
    let live = |s: usize| reqs.iter().enumerate().filter(move |(_, r)| r.first <= s && s <= r.last);
    let Some((step, bytes)) = (0..steps).map(|s| (s, live_bytes(c, s))).max_by_key(|(s, b)| (*b, usize::MAX - s))
    else {
        return "peak: no arena tensors".into();
    };
    let mut at: Vec<(usize, &str)> =
        live(step).map(|(i, r)| (r.size, c.program.tensors[c.buffers.tensor[i]].name.as_str())).collect();
    at.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(b.1)));
    let largest: Vec<String> = at.iter().take(6).map(|(b, n)| format!("{n}:{b}")).collect();
    format!(
        "peak: step={step} node={} live_bytes={bytes} live_tensors={} largest={}",
        c.program.steps[step].node,
        at.len(),
        largest.join(",")
    )
}

/// The precision calibration, when one ran: one `precision:` line per tensor
/// kept in f32, then `calibration: pairs=<n> float_tensors=<n> kept_f32=<n>
/// max_abs=<value> max_abs_tensor=<name>`. Empty without calibration.
pub fn calibration(c: &Compiled) -> String {
    let Some(cal) = &c.calibration else { return String::new() };
    let mut s = String::new();
    for t in cal.tensors.iter().filter(|t| t.keep_f32.is_some()) {
        let _ = writeln!(
            s,
            "precision: tensor={} max_abs={:.4e} subnormal_pct={:.2} storage=f32 reason={}",
            t.name,
            t.max_abs,
            100.0 * t.subnormal_fraction,
            t.keep_f32.unwrap_or("")
        );
    }
    let top = cal.tensors.iter().max_by(|a, b| a.max_abs.total_cmp(&b.max_abs));
    let _ = writeln!(
        s,
        "calibration: pairs={} float_tensors={} kept_f32={} max_abs={:.4e} max_abs_tensor={}",
        cal.pairs,
        cal.tensors.len(),
        cal.keep_f32().len(),
        top.map_or(0.0, |t| t.max_abs),
        top.map_or("-", |t| t.name.as_str())
    );
    s
}
