//! Remove nodes none of whose outputs reach a graph output.

use crate::ir::Graph;

/// Run the pass; returns how many nodes were removed.
pub fn run(g: &mut Graph) -> usize {
    let mut live = vec![false; g.tensors.len()];
    for o in &g.outputs {
        live[*o] = true;
    }
    let mut keep = vec![false; g.nodes.len()];
    for (i, n) in g.nodes.iter().enumerate().rev() {
        if n.outputs.iter().any(|o| live[*o]) {
            keep[i] = true;
            for t in n.inputs.iter().flatten() {
                live[*t] = true;
            }
        }
    }
    let before = g.nodes.len();
    let mut k = 0;
    g.nodes.retain(|_| {
        k += 1;
        keep[k - 1]
    });
    before - g.nodes.len()
}
