//! The generator's own intermediate representation, free of protobuf types.
//!
//! A [`Graph`] owns a table of [`Tensor`]s (indexed by [`TensorId`]) and a list
//! of [`Node`]s in topological order. Tensor shapes are filled in by
//! specialisation ([`crate::passes::specialise`]); from then on every shape is
//! concrete. Constant tensors carry their [`Value`].

mod op;
mod value;

pub use op::*;
pub use value::{Data, Value};

/// Index into [`Graph::tensors`].
pub type TensorId = usize;

/// Element type of a tensor as the model declares it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum ElemType {
    /// Any floating-point type (f16/f32/f64 in the file; computed as f16/f32).
    Float,
    /// Any integer type (computed exactly as i64).
    Int,
    /// Boolean (stored as 0/1 in i64).
    Bool,
}

/// A dimension of a graph input before specialisation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Dim {
    /// A fixed size.
    Fixed(usize),
    /// A named symbol (`height`, `width`, ...) or an anonymous unknown.
    Symbol(String),
}

/// A tensor: a graph input, an initializer, or a node output.
#[derive(Debug, Clone)]
pub struct Tensor {
    /// ONNX name.
    pub name: String,
    /// Element type.
    pub elem: ElemType,
    /// Concrete shape, once inferred.
    pub shape: Option<Vec<usize>>,
    /// Value, if the tensor is a constant (initializer or folded).
    pub value: Option<Value>,
}

impl Tensor {
    /// Number of elements (0 while the shape is unknown).
    pub fn numel(&self) -> usize {
        self.shape.as_ref().map_or(0, |s| s.iter().product())
    }
}

/// One operator application.
#[derive(Debug, Clone)]
pub struct Node {
    /// ONNX node name (synthesised as `#<index>` when the file has none).
    pub name: String,
    /// ONNX operator type as written in the file.
    pub op_type: String,
    /// The decoded operator and attributes.
    pub op: Op,
    /// Inputs; `None` for an omitted optional input.
    pub inputs: Vec<Option<TensorId>>,
    /// Outputs.
    pub outputs: Vec<TensorId>,
}

impl Node {
    /// Input `i`, if present.
    pub fn input(&self, i: usize) -> Option<TensorId> {
        self.inputs.get(i).copied().flatten()
    }
}

/// A graph input with its declared dimensions.
#[derive(Debug, Clone)]
pub struct Input {
    /// The tensor.
    pub tensor: TensorId,
    /// Declared dimensions.
    pub dims: Vec<Dim>,
}

/// The model.
#[derive(Debug, Clone, Default)]
pub struct Graph {
    /// All tensors.
    pub tensors: Vec<Tensor>,
    /// Nodes in topological order.
    pub nodes: Vec<Node>,
    /// Runtime inputs (initializers excluded), in file order.
    pub inputs: Vec<Input>,
    /// Outputs, in file order.
    pub outputs: Vec<TensorId>,
}

impl Graph {
    /// Add a tensor, returning its id.
    pub fn add_tensor(&mut self, t: Tensor) -> TensorId {
        self.tensors.push(t);
        self.tensors.len() - 1
    }

    /// Add a constant tensor.
    pub fn add_const(&mut self, name: String, value: Value) -> TensorId {
        let elem = value.elem();
        self.add_tensor(Tensor { name, elem, shape: Some(value.shape.clone()), value: Some(value) })
    }

    /// The tensor `id`.
    pub fn tensor(&self, id: TensorId) -> &Tensor {
        &self.tensors[id]
    }

    /// Shape of `id` (empty while unknown).
    pub fn shape(&self, id: TensorId) -> &[usize] {
        self.tensors[id].shape.as_deref().unwrap_or(&[])
    }

    /// Constant value of `id`, if it is a constant.
    pub fn value(&self, id: TensorId) -> Option<&Value> {
        self.tensors[id].value.as_ref()
    }

    /// For every tensor, the indices of the nodes that read it.
    pub fn consumers(&self) -> Vec<Vec<usize>> {
        let mut c = vec![Vec::new(); self.tensors.len()];
        for (i, n) in self.nodes.iter().enumerate() {
            for t in n.inputs.iter().flatten() {
                if !c[*t].contains(&i) {
                    c[*t].push(i);
                }
            }
        }
        c
    }

    /// For every tensor, the node that writes it.
    pub fn producers(&self) -> Vec<Option<usize>> {
        let mut p = vec![None; self.tensors.len()];
        for (i, n) in self.nodes.iter().enumerate() {
            for t in &n.outputs {
                p[*t] = Some(i);
            }
        }
        p
    }

    /// True when `id` is a graph output.
    pub fn is_output(&self, id: TensorId) -> bool {
        self.outputs.contains(&id)
    }

    /// Replace every use of `from` (node inputs and graph outputs) with `to`.
    pub fn replace_uses(&mut self, from: TensorId, to: TensorId) {
        for n in &mut self.nodes {
            for i in n.inputs.iter_mut().flatten() {
                if *i == from {
                    *i = to;
                }
            }
        }
        for o in &mut self.outputs {
            if *o == from {
                *o = to;
            }
        }
    }
}

impl Graph {
    /// For every tensor, the tensor whose buffer it shares: views (Reshape,
    /// Squeeze, Unsqueeze, Flatten, Identity) of a runtime tensor alias it;
    /// every other tensor is its own root.
    pub fn alias_roots(&self) -> Vec<TensorId> {
        let mut root: Vec<TensorId> = (0..self.tensors.len()).collect();
        for n in &self.nodes {
            if let (true, Some(x), Some(y)) = (n.op.is_view(), n.input(0), n.outputs.first()) {
                if self.tensors[x].value.is_none() {
                    root[*y] = root[x];
                }
            }
        }
        root
    }
}
