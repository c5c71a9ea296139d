//! One generated kernel against tract on one input pair: the checks of
//! [`crate::tolerance`], with a summary line for the log.

use std::path::Path;

use cgi_stereo_runtime as rt;
use stereo_demo::{metrics, reference::Reference};

use crate::inputs::Pair;
use crate::tolerance::{self, within, Precision};
use crate::{depth, Kernel, Recorder};

/// Measured differences of one comparison.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Relative L2 of the cost volume.
    pub cost_rel_l2: f64,
    /// Max |difference| of the cost volume.
    pub cost_max_abs: f64,
    /// Share of quarter-scale pixels selecting the same top-2 pair (%).
    pub agree_pct: f64,
    /// Disparity mean |difference| on fully agreeing pixels (px).
    pub disp_mean_abs: f64,
    /// Disparity max |difference| on fully agreeing pixels (px).
    pub disp_max_abs: f64,
    /// Problems found (empty = pass).
    pub failures: Vec<String>,
}

/// The precision a kernel was built with.
pub fn precision(k: &Kernel) -> Precision {
    if k.f32_reference {
        Precision::F32
    } else {
        Precision::F16
    }
}

/// Run `k` and tract on `pair` and check cost volume, top-2 agreement and disparity.
pub fn compare(k: &Kernel, pair: &Pair) -> Outcome {
    let p = precision(k);
    let depths = depth::depths(Path::new(k.onnx), k.fused);
    let (l_cost, l_disp) = (depths[k.cost], depths["disparity"]);
    let mut rec = Recorder::default();
    let ours = (k.run)(rt::image::Images::Rgb8 { left: &pair.left, right: &pair.right }, &mut rec).expect("inference");
    let cost = rec.get(k.cost).expect("cost volume reported").to_vec();
    let reference = Reference::new(Path::new(k.onnx), k.h, k.w, &["disparity".into(), k.cost.into()]).expect("tract");
    let outs = reference.run(&pair.left_f32, &pair.right_f32).expect("tract run");
    let (ref_disp, ref_cost) = (&outs[0], &outs[1]);
    let mut failures = Vec::new();

    let cost_rel_l2 = metrics::rel_l2(&cost, ref_cost);
    let cost_max_abs = metrics::max_abs(&cost, ref_cost);
    let scale = ref_cost.iter().fold(0f64, |m, v| m.max(v.abs() as f64));
    let (tol_rel, tol_abs) = (tolerance::rel_l2(p, l_cost), tolerance::max_abs(p, l_cost) * scale);
    if !within(cost_rel_l2, tol_rel) {
        failures.push(format!("cost volume rel L2 {cost_rel_l2:.3e} > {tol_rel:.3e} (depth {l_cost})"));
    }
    if !within(cost_max_abs, tol_abs) {
        failures.push(format!("cost volume max abs {cost_max_abs:.3e} > {tol_abs:.3e}"));
    }

    let ours_top = metrics::top2(&cost, k.levels);
    let ref_top = metrics::top2(ref_cost, k.levels);
    let agree: Vec<bool> = ours_top.iter().zip(&ref_top).map(|(a, b)| a.0 == b.0).collect();
    let must = ref_top.iter().zip(&agree).filter(|(r, a)| r.1 as f64 > 2.0 * cost_max_abs && !**a).count();
    if must > 0 {
        failures.push(format!(
            "{must} well-conditioned pixels (gap > 2 x {cost_max_abs:.2e}) select a different top-2 pair"
        ));
    }
    let (agree_pct, disp_mean_abs, disp_max_abs) = metrics::agreement(&ours, ref_disp, &agree, k.h, k.w);

    // Disparity on the pixels whose whole 3x3 quarter neighbourhood agrees.
    let (wq, hq) = (k.w / 4, k.h / 4);
    let mut sel_ours = Vec::new();
    let mut sel_ref = Vec::new();
    for y in 0..k.h {
        for x in 0..k.w {
            let ok = (-1i64..=1).all(|dy| {
                (-1i64..=1).all(|dx| {
                    let (yy, xx) = ((y / 4) as i64 + dy, (x / 4) as i64 + dx);
                    yy < 0 || xx < 0 || yy as usize >= hq || xx as usize >= wq || agree[yy as usize * wq + xx as usize]
                })
            });
            if ok {
                sel_ours.push(ours[y * k.w + x]);
                sel_ref.push(ref_disp[y * k.w + x]);
            }
        }
    }
    let disp_rel = metrics::rel_l2(&sel_ours, &sel_ref);
    let tol_disp = tolerance::rel_l2(p, l_disp);
    if !within(disp_rel, tol_disp) {
        failures.push(format!("disparity rel L2 on agreeing pixels {disp_rel:.3e} > {tol_disp:.3e} (depth {l_disp})"));
    }
    println!(
        "{} / {}: cost_rel_l2={cost_rel_l2:.3e} (tol {tol_rel:.1e}) cost_max_abs={cost_max_abs:.3e} (tol {tol_abs:.1e}) agree_pct={agree_pct:.2} disp_rel_l2={disp_rel:.3e} (tol {tol_disp:.1e}) disp_mean_abs_px={disp_mean_abs:.4} disp_max_abs_px={disp_max_abs:.4}",
        k.name, pair.name
    );
    Outcome { cost_rel_l2, cost_max_abs, agree_pct, disp_mean_abs, disp_max_abs, failures }
}
