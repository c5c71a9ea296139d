//! A small builder of ONNX models in Rust, for tests and tools that need
//! graphs without Python (the generator's own tests, differential testing
//! against tract, fuzzing).

use prost::Message;

use super::*;

/// An attribute value.
#[derive(Debug, Clone, PartialEq)]
pub enum Attr {
    /// INT.
    Int(i64),
    /// FLOAT.
    Float(f32),
    /// STRING.
    Str(String),
    /// INTS.
    Ints(Vec<i64>),
    /// FLOATS.
    Floats(Vec<f32>),
}

/// A model under construction (default domain, opset 18 unless changed).
#[derive(Debug, Clone, Default)]
pub struct ModelBuilder {
    /// The graph so far.
    pub graph: GraphProto,
    /// Default-domain opset.
    pub opset: i64,
}

impl ModelBuilder {
    /// An empty graph at opset 18.
    pub fn new() -> Self {
        ModelBuilder { graph: GraphProto::default(), opset: 18 }
    }

    /// A float input; `None` dims are symbolic.
    pub fn input(&mut self, name: &str, dims: &[Option<i64>]) -> &mut Self {
        let dim = dims
            .iter()
            .enumerate()
            .map(|(i, d)| DimensionProto { dim_value: *d, dim_param: d.is_none().then(|| format!("{name}_{i}")) })
            .collect();
        self.graph.input.push(ValueInfoProto {
            name: name.into(),
            r#type: Some(TypeProto {
                tensor_type: Some(TensorTypeProto {
                    elem_type: data_type::FLOAT,
                    shape: Some(TensorShapeProto { dim }),
                }),
            }),
        });
        self
    }

    /// A float initializer.
    pub fn init_f32(&mut self, name: &str, dims: &[i64], data: Vec<f32>) -> &mut Self {
        self.graph.initializer.push(TensorProto {
            name: name.into(),
            dims: dims.to_vec(),
            data_type: data_type::FLOAT,
            float_data: data,
            ..Default::default()
        });
        self
    }

    /// An int64 initializer.
    pub fn init_i64(&mut self, name: &str, dims: &[i64], data: Vec<i64>) -> &mut Self {
        self.graph.initializer.push(TensorProto {
            name: name.into(),
            dims: dims.to_vec(),
            data_type: data_type::INT64,
            int64_data: data,
            ..Default::default()
        });
        self
    }

    /// A node.
    pub fn node(
        &mut self,
        name: &str,
        op: &str,
        inputs: &[&str],
        outputs: &[&str],
        attrs: Vec<(&str, Attr)>,
    ) -> &mut Self {
        let attribute = attrs
            .into_iter()
            .map(|(n, a)| {
                let mut p = AttributeProto { name: n.into(), ..Default::default() };
                match a {
                    Attr::Int(v) => (p.r#type, p.i) = (attribute_type::INT, v),
                    Attr::Float(v) => (p.r#type, p.f) = (attribute_type::FLOAT, v),
                    Attr::Str(v) => (p.r#type, p.s) = (attribute_type::STRING, v.into_bytes()),
                    Attr::Ints(v) => (p.r#type, p.ints) = (attribute_type::INTS, v),
                    Attr::Floats(v) => (p.r#type, p.floats) = (attribute_type::FLOATS, v),
                }
                p
            })
            .collect();
        self.graph.node.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: outputs.iter().map(|s| s.to_string()).collect(),
            name: name.into(),
            op_type: op.into(),
            domain: String::new(),
            attribute,
        });
        self
    }

    /// A graph output (type left to inference).
    pub fn output(&mut self, name: &str) -> &mut Self {
        self.graph.output.push(ValueInfoProto { name: name.into(), r#type: None });
        self
    }

    /// The model proto.
    pub fn model(&self) -> ModelProto {
        ModelProto {
            ir_version: 8,
            opset_import: vec![OperatorSetIdProto { domain: String::new(), version: self.opset }],
            producer_name: "cgi-stereo-codegen onnx::build".into(),
            producer_version: String::new(),
            graph: Some(self.graph.clone()),
        }
    }

    /// The encoded model.
    pub fn bytes(&self) -> Vec<u8> {
        self.model().encode_to_vec()
    }
}
