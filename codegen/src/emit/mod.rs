//! Emission: a compiled model to one Rust module (through the tera template
//! `templates/module.rs.tera`) and its weight blob.

mod params;

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::compile::Compiled;
use crate::error::{Error, Result};
use crate::lower::{Kernel, Operand, Step};
use crate::passes::precision::Storage;
use crate::report;

const TEMPLATE: &str = include_str!("../../templates/module.rs.tera");

#[derive(Serialize)]
struct StepView {
    comment: String,
    lines: Vec<String>,
}

/// Files written for one module.
#[derive(Debug, Clone)]
pub struct Emitted {
    /// The Rust source (include it with `include!`).
    pub source: PathBuf,
    /// The weight blob it embeds with `include_bytes!`.
    pub weights: PathBuf,
}

/// Write `<name>.rs` and `<name>.weights.bin` into `dir`.
pub fn write(c: &Compiled, name: &str, dir: &Path) -> Result<Emitted> {
    let weights_file = format!("{name}.weights.bin");
    let code = render(c, name, &weights_file)?;
    let source = dir.join(format!("{name}.rs"));
    let weights = dir.join(&weights_file);
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| Error::Io { path, source }
    };
    std::fs::write(&weights, c.program.weights.pack()).map_err(io(&weights))?;
    std::fs::write(&source, code).map_err(io(&source))?;
    Ok(Emitted { source, weights })
}

/// Render the module source.
pub fn render(c: &Compiled, name: &str, weights_file: &str) -> Result<String> {
    if c.program.output.is_none() {
        return Err(Error::Config("a generic graph (GraphIo::Generic) is executed in-process, not emitted".into()));
    }
    if let Some(s) = &c.options.weights_section {
        if s.is_empty() || !s.chars().all(|ch| ch.is_ascii_alphanumeric() || "._$".contains(ch)) {
            return Err(Error::Config(format!("weights link section '{s}' is not a valid section name")));
        }
    }
    if !name.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
        || name.starts_with(|ch: char| ch.is_ascii_digit())
        || name.is_empty()
    {
        return Err(Error::Config(format!("module name '{name}' is not a Rust identifier")));
    }
    let p = &c.program;
    let views = p.views();
    let steps: Vec<StepView> = p.steps.iter().enumerate().map(|(i, s)| step(c, i, s, &views)).collect();
    let mut ctx = tera::Context::new();
    ctx.insert("doc", &doc(c, name));
    ctx.insert("name", name);
    ctx.insert("height", &c.options.height);
    ctx.insert("width", &c.options.width);
    ctx.insert("arena_bytes", &c.plan.arena_bytes);
    ctx.insert("weight_bytes", &c.program.weights.size());
    ctx.insert("macs", &c.macs());
    ctx.insert("weights_file", weights_file);
    ctx.insert("weights_section", &c.options.weights_section);
    ctx.insert("steps", &steps);
    let mut tera = tera::Tera::new();
    tera.add_raw_template("module.rs", TEMPLATE).map_err(|e| Error::Template(e.to_string()))?;
    tera.render("module.rs", &ctx).map_err(|e| Error::Template(format!("{e:?}")))
}

/// The module's doc comment: what it is, how to call it, and the plan table.
fn doc(c: &Compiled, name: &str) -> String {
    let mut lines = vec![
        format!(
            "CGI-Stereo compiled for {}x{} (`{name}`): fixed shapes, no heap, fp16 weights and activations.",
            c.options.height, c.options.width
        ),
        String::new(),
        format!(
            "Arena {} bytes (lower bound of this schedule {}, without reuse {}); weights {} bytes; {} MACs.",
            c.plan.arena_bytes,
            c.lower_bound,
            c.naive,
            c.program.weights.size(),
            c.macs()
        ),
        String::new(),
        "```text".into(),
    ];
    lines.extend(report::table(c).lines().map(str::to_string));
    lines.push(report::totals(c));
    lines.push("```".into());
    lines
        .iter()
        .map(|l| if l.is_empty() { "///".to_string() } else { format!("/// {l}") })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Where a tensor is.
enum Place {
    Arena { offset: usize, len: usize, storage: Storage },
    Output { len: usize },
}

fn place(c: &Compiled, t: usize) -> Place {
    let info = &c.program.tensors[t];
    match (c.offsets[t], info.storage) {
        (Some(offset), Some(storage)) if Some(t) != c.program.output => {
            Place::Arena { offset, len: info.numel(), storage }
        }
        _ => Place::Output { len: info.numel() },
    }
}

fn step(c: &Compiled, i: usize, s: &Step, views: &std::collections::HashMap<usize, Vec<usize>>) -> StepView {
    let p = &c.program;
    let out0 = s.outputs.first().map(|o| &p.tensors[*o]);
    let comment = format!(
        "#{i} {} ({}) -> {} {:?} {}",
        s.node,
        s.op_type,
        out0.map_or("", |t| t.name.as_str()),
        out0.map_or(&[][..], |t| t.shape.as_slice()),
        out0.and_then(|t| t.storage).map_or("-".into(), |st| format!("{st:?}").to_lowercase())
    );
    let mut lines = Vec::new();
    // Outputs: carve the arena ones, or take the caller's buffer.
    let mut carve = Vec::new();
    let mut out_exprs = Vec::new();
    let mut out_lens = Vec::new();
    for (k, o) in s.outputs.iter().enumerate() {
        match place(c, *o) {
            Place::Arena { offset, len, storage } => {
                carve.push((k, offset, len, storage));
                out_lens.push(len);
            }
            Place::Output { len } => out_lens.push(len),
        }
        out_exprs.push(format!("y{k}"));
    }
    if carve.is_empty() {
        lines.push("let s = rt::arena::Shared::whole(&*a);".into());
    } else {
        let ranges: Vec<String> =
            carve.iter().map(|(_, off, len, st)| format!("({off}, {})", len * st.bytes())).collect();
        let names: Vec<String> = carve.iter().map(|(k, ..)| format!("y{k}")).collect();
        lines.push(format!("let (s, [{}]) = rt::arena::carve(&mut *a, [{}])?;", names.join(", "), ranges.join(", ")));
        for (k, _, len, st) in &carve {
            lines.push(format!("let y{k} = rt::arena::typed::<{}>(y{k}, {len})?;", st.rust()));
        }
    }
    for (k, o) in s.outputs.iter().enumerate() {
        if let Place::Output { .. } = place(c, *o) {
            lines.push(format!("let y{k}: &mut [f32] = &mut disparity[..];"));
        }
    }
    // Inputs.
    let mut in_exprs = Vec::new();
    let mut in_lens = Vec::new();
    for op in &s.inputs {
        match op {
            Operand::Tensor(t) => match place(c, *t) {
                Place::Arena { offset, len, storage } => {
                    in_exprs.push(format!("s.get::<{}>({offset}, {len})?", storage.rust()));
                    in_lens.push(len);
                }
                Place::Output { len } => {
                    in_exprs.push("&disparity[..]".into());
                    in_lens.push(len);
                }
            },
            Operand::Weight(wi) => {
                let e = &p.weights.entries[*wi];
                in_exprs.push(format!("rt::arena::blob::<{}>(w, {}, {})?", e.format.rust(), e.offset, e.len()));
                in_lens.push(e.len());
            }
        }
    }
    let f = params::function(&s.kernel);
    match (&s.kernel, params::literal(&s.kernel)) {
        (Kernel::Tensor { .. }, _) => {}
        (Kernel::Input { index, h, w }, _) => {
            let lut = &p.weights.entries[p.rgb_lut];
            lines.push(format!("const _: () = assert!({} == 3 * {h} * {w});", out_lens[0]));
            lines.push(format!(
                "{f}(par, &images, {index}, {h}, {w}, rt::arena::blob::<f32>(w, {}, {})?, y0)?;",
                lut.offset,
                lut.len()
            ));
        }
        (k, Some((ty, lit))) => {
            lines.push(format!("const P: {ty} = {lit};"));
            let (check, args) = match k {
                Kernel::Conv(_) | Kernel::ConvTranspose(_) | Kernel::Winograd(_) => {
                    let (b_len, b_expr) = match in_exprs.get(2) {
                        Some(e) => (in_lens[2], format!("Some({e})")),
                        None => (0, "None".into()),
                    };
                    // A Winograd convolution also takes its work buffer.
                    let (work_len, work) = match out_lens.get(1) {
                        Some(n) => (format!(", {n}"), ", y1"),
                        None => (String::new(), ""),
                    };
                    (
                        format!("P.check({}, {}, {b_len}, {}{work_len})", in_lens[0], in_lens[1], out_lens[0]),
                        format!("par, &P, {}, {}, {b_expr}, y0{work}", in_exprs[0], in_exprs[1]),
                    )
                }
                // Both split their output rows over the tasks.
                Kernel::Binary(_) | Kernel::ContextUpsample(_) => (
                    format!("P.check({}, {}, {})", in_lens[0], in_lens[1], out_lens[0]),
                    format!("par, &P, {}, {}, y0", in_exprs[0], in_exprs[1]),
                ),
                Kernel::Select(_) => (
                    format!("P.check({}, {}, {}, {})", in_lens[0], in_lens[1], in_lens[2], out_lens[0]),
                    format!("&P, {}, {}, {}, y0", in_exprs[0], in_exprs[1], in_exprs[2]),
                ),
                Kernel::TopK(_) => (
                    format!("P.check({}, {}, {})", in_lens[0], out_lens[0], out_lens[1]),
                    format!("&P, {}, y0, y1", in_exprs[0]),
                ),
                Kernel::ConvPair(_) => (
                    format!(
                        "P.check({}, {}, {}, {}, {}, {}, {})",
                        in_lens[0], in_lens[1], in_lens[2], in_lens[3], in_lens[4], out_lens[0], out_lens[1]
                    ),
                    format!(
                        "par, &P, {}, ({}, {}), ({}, {}), y0, y1",
                        in_exprs[0], in_exprs[1], in_exprs[2], in_exprs[3], in_exprs[4]
                    ),
                ),
                Kernel::Afv(a) => {
                    // The consumer convolution's weight and bias, when one is fused.
                    let (next_w, next_b, next) = match (&a.next, in_exprs.get(7), in_exprs.get(8)) {
                        (Some(n), Some(w), Some(b)) => {
                            (in_lens[7], format!(" && {} == {}", in_lens[8], n.conv.c_out), format!("Some(({w}, {b}))"))
                        }
                        _ => (0, String::new(), "None".into()),
                    };
                    (
                        format!(
                            "P.check({}, {}, {}, {}, {}, {next_w}, {}, {}, {}) && {} == P.stem.c_out && {} == P.agg.c_out{next_b}",
                            in_lens[0], in_lens[1], in_lens[2], in_lens[3], in_lens[5], out_lens[0], out_lens[1], out_lens[2], in_lens[4], in_lens[6]
                        ),
                        format!(
                            "par, &P, {}, {}, {}, ({}, {}), ({}, {}), {next}, y0, y1, y2",
                            in_exprs[0], in_exprs[1], in_exprs[2], in_exprs[3], in_exprs[4], in_exprs[5], in_exprs[6]
                        ),
                    )
                }
                Kernel::Cgf(_) => {
                    // The F(2x2, 5x5) work, where the block has it.
                    let (wlen, wwork) = match out_lens.get(2) {
                        Some(len) => (len.to_string(), "y2"),
                        None => ("0".into(), "&mut []"),
                    };
                    (
                        format!(
                            "P.check({}, {}, [{}, {}, {}], {}, [{}, {wlen}]) && {} == P.channels && {} == P.channels && {} == P.channels",
                            in_lens[0], in_lens[1], in_lens[2], in_lens[4], in_lens[6], out_lens[0], out_lens[1], in_lens[3], in_lens[5], in_lens[7]
                        ),
                        format!(
                            "par, &P, {}, {}, ({}, {}), ({}, {}), ({}, {}), y0, y1, {wwork}",
                            in_exprs[0], in_exprs[1], in_exprs[2], in_exprs[3], in_exprs[4], in_exprs[5], in_exprs[6], in_exprs[7]
                        ),
                    )
                }
                Kernel::Softmax(_) | Kernel::TopKRegression(_) | Kernel::Place(_) | Kernel::Strided(_) => {
                    (format!("P.check({}, {})", in_lens[0], out_lens[0]), format!("par, &P, {}, y0", in_exprs[0]))
                }
                Kernel::Resize(_) | Kernel::Gather(_) => (
                    format!("P.check({}, {}, {})", in_lens[0], in_lens[1], out_lens[0]),
                    format!("&P, {}, {}, y0", in_exprs[0], in_exprs[1]),
                ),
                _ => (format!("P.check({}, {})", in_lens[0], out_lens[0]), format!("&P, {}, y0", in_exprs[0])),
            };
            lines.push(format!("const _: () = assert!({check});"));
            lines.push(format!("{f}({args})?;"));
        }
        (_, None) => {}
    }
    // Report each output and every view of it (same buffer, own name and shape).
    // A concatenation is reported after each placement; the last report is complete.
    for (k, o) in s.outputs.iter().enumerate().filter(|(_, o)| !p.tensors[**o].scratch) {
        for t in std::iter::once(o).chain(views.get(o).into_iter().flatten()) {
            let info = &p.tensors[*t];
            lines.push(format!("probe.tensor({:?}, &{:?}, rt::Element::probe_data(&*y{k}));", info.name, info.shape));
        }
    }
    StepView { comment, lines }
}
