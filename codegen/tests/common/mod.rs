//! Building small ONNX models in Rust for the generator's tests.

#![allow(dead_code)]

use cgi_stereo_codegen::onnx::*;
use prost::Message;

/// A graph under construction.
#[derive(Default)]
pub struct Model {
    pub graph: GraphProto,
    pub opset: i64,
}

/// An attribute.
pub enum A {
    I(i64),
    F(f32),
    S(&'static str),
    Is(Vec<i64>),
}

impl Model {
    pub fn new() -> Self {
        Model { graph: GraphProto::default(), opset: 18 }
    }

    /// A float input with dims (`None` = symbolic).
    pub fn input(&mut self, name: &str, dims: &[Option<i64>]) -> &mut Self {
        let dim = dims
            .iter()
            .enumerate()
            .map(|(i, d)| DimensionProto { dim_value: *d, dim_param: d.is_none().then(|| format!("s{i}")) })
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

    /// The two images, `[1, 3, H, W]` with symbolic H and W.
    pub fn images(&mut self) -> &mut Self {
        self.input("left", &[Some(1), Some(3), None, None]).input("right", &[Some(1), Some(3), None, None])
    }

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

    pub fn node(
        &mut self,
        name: &str,
        op: &str,
        inputs: &[&str],
        outputs: &[&str],
        attrs: Vec<(&str, A)>,
    ) -> &mut Self {
        let attribute = attrs
            .into_iter()
            .map(|(n, a)| {
                let mut p = AttributeProto { name: n.into(), ..Default::default() };
                match a {
                    A::I(v) => (p.r#type, p.i) = (attribute_type::INT, v),
                    A::F(v) => (p.r#type, p.f) = (attribute_type::FLOAT, v),
                    A::S(v) => (p.r#type, p.s) = (attribute_type::STRING, v.as_bytes().to_vec()),
                    A::Is(v) => (p.r#type, p.ints) = (attribute_type::INTS, v),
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

    pub fn output(&mut self, name: &str) -> &mut Self {
        self.graph.output.push(ValueInfoProto { name: name.into(), r#type: None });
        self
    }

    pub fn bytes(&self) -> Vec<u8> {
        ModelProto {
            ir_version: 8,
            opset_import: vec![OperatorSetIdProto { domain: String::new(), version: self.opset }],
            producer_name: "test".into(),
            producer_version: String::new(),
            graph: Some(self.graph.clone()),
        }
        .encode_to_vec()
    }
}

/// Compile ONNX bytes at `h x w`.
pub fn compile(bytes: &[u8], h: usize, w: usize) -> cgi_stereo_codegen::Result<cgi_stereo_codegen::Compiled> {
    let src = cgi_stereo_codegen::parse::decode(bytes, std::path::Path::new("test.onnx"))?;
    cgi_stereo_codegen::compile::compile_source(&src, &cgi_stereo_codegen::Options::new(h, w))
}

/// A valid minimal model: disparity = ReduceMean(left + right over channels).
pub fn minimal() -> Model {
    let mut m = Model::new();
    m.images()
        .init_i64("axes", &[1], vec![1])
        .node("sum", "Add", &["left", "right"], &["s"], vec![])
        .node("mean", "ReduceMean", &["s", "axes"], &["disparity"], vec![("keepdims", A::I(0))])
        .output("disparity");
    m
}
