//! A small ONNX graph builder over the protobuf types: unique tensor names, initializers,
//! nodes, typed inputs and outputs, and the model wrapper with opset and metadata.
//!
//! onnx-ir re-exports the outer message types only; the nested ones (dimensions, tensor types,
//! opset ids, string entries) are filled through `Default::default()` and their generated
//! setters, never named.

use onnx_ir::{
    AttributeProto, AttributeType, GraphProto, Message, ModelProto, NodeProto, TensorProto,
    ValueInfoProto,
};

use crate::error::Error;

/// `TensorProto.DataType` values (onnx.proto).
const FLOAT: i32 = 1;
const INT64: i32 = 7;
const FLOAT16: i32 = 10;

/// IR version 8 goes with opset 17 (onnx `helper.VERSION_TABLE`: 1.12 → IR 8, opset 17).
const IR_VERSION: i64 = 8;

/// Number format of float tensors in the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Precision {
    F32,
    F16,
}

/// A node attribute.
pub(crate) enum Attr {
    Int(&'static str, i64),
    Ints(&'static str, Vec<i64>),
    Str(&'static str, &'static str),
}

pub(crate) struct Graph {
    proto: GraphProto,
    precision: Precision,
}

impl Graph {
    pub(crate) fn new(precision: Precision) -> Self {
        let mut proto = GraphProto::new();
        proto.name = "gazegate-yolov9".into();
        Self { proto, precision }
    }

    pub(crate) fn node_count(&self) -> usize {
        self.proto.node.len()
    }

    fn float_type(&self) -> i32 {
        match self.precision {
            Precision::F32 => FLOAT,
            Precision::F16 => FLOAT16,
        }
    }

    /// A float value info `[batch, dims...]`, batch symbolic when `None`.
    fn value_info(&self, name: &str, batch: Option<usize>, dims: &[usize]) -> ValueInfoProto {
        let mut info = ValueInfoProto::new();
        info.name = name.into();
        let tensor = info.type_.mut_or_insert_default().mut_tensor_type();
        tensor.elem_type = self.float_type();
        let shape = tensor.shape.mut_or_insert_default();
        shape.dim.push(Default::default());
        let first = shape.dim.last_mut().expect("just pushed");
        match batch {
            Some(n) => first.set_dim_value(n as i64),
            None => first.set_dim_param("batch".into()),
        }
        for &d in dims {
            shape.dim.push(Default::default());
            shape
                .dim
                .last_mut()
                .expect("just pushed")
                .set_dim_value(d as i64);
        }
        info
    }

    pub(crate) fn input(&mut self, name: &str, batch: Option<usize>, dims: [usize; 3]) -> String {
        let info = self.value_info(name, batch, &dims);
        self.proto.input.push(info);
        name.to_string()
    }

    /// Declare `tensor` a graph output named `name` (an Identity when the names differ).
    pub(crate) fn output(
        &mut self,
        tensor: &str,
        name: &str,
        batch: Option<usize>,
        dims: [usize; 2],
    ) {
        if tensor != name {
            let mut node = NodeProto::new();
            node.op_type = "Identity".into();
            node.name = format!("{name}.identity");
            node.input.push(tensor.to_string());
            node.output.push(name.to_string());
            self.proto.node.push(node);
        }
        let info = self.value_info(name, batch, &dims);
        self.proto.output.push(info);
    }

    fn float_tensor(&self, name: &str, dims: &[usize], values: &[f32]) -> TensorProto {
        let mut t = TensorProto::new();
        t.name = name.into();
        t.dims = dims.iter().map(|&d| d as i64).collect();
        let bytes: Vec<u8> = match self.precision {
            Precision::F32 => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Precision::F16 => values
                .iter()
                .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
                .collect(),
        };
        t.data_type = self.float_type();
        t.raw_data = bytes.into();
        t
    }

    /// A float initializer (a weight) named after its state-dict key.
    pub(crate) fn weight(&mut self, name: &str, dims: &[usize], values: Vec<f32>) -> String {
        let t = self.float_tensor(name, dims, &values);
        self.proto.initializer.push(t);
        name.to_string()
    }

    /// A float constant in the graph's precision.
    pub(crate) fn constant(&mut self, name: &str, dims: &[usize], values: &[f32]) -> String {
        let t = self.float_tensor(name, dims, values);
        self.proto.initializer.push(t);
        name.to_string()
    }

    /// A float32 constant whatever the precision (Resize scales are always float32).
    pub(crate) fn const_f32(&mut self, name: &str, dims: &[usize], values: &[f32]) -> String {
        let mut t = TensorProto::new();
        t.name = name.into();
        t.dims = dims.iter().map(|&d| d as i64).collect();
        t.data_type = FLOAT;
        t.raw_data = values
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>()
            .into();
        self.proto.initializer.push(t);
        name.to_string()
    }

    /// An int64 constant (shapes, split sizes).
    pub(crate) fn const_i64(&mut self, name: &str, dims: &[usize], values: &[i64]) -> String {
        let mut t = TensorProto::new();
        t.name = name.into();
        t.dims = dims.iter().map(|&d| d as i64).collect();
        t.data_type = INT64;
        t.raw_data = values
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>()
            .into();
        self.proto.initializer.push(t);
        name.to_string()
    }

    /// A node with one output, named `<name>.out`.
    pub(crate) fn node(
        &mut self,
        op: &str,
        name: &str,
        inputs: &[String],
        attrs: Vec<Attr>,
    ) -> String {
        self.node_multi(op, name, inputs, 1, attrs).remove(0)
    }

    /// A node with `outputs` outputs, named `<name>.out<i>`.
    pub(crate) fn node_multi(
        &mut self,
        op: &str,
        name: &str,
        inputs: &[String],
        outputs: usize,
        attrs: Vec<Attr>,
    ) -> Vec<String> {
        let mut node = NodeProto::new();
        node.op_type = op.into();
        node.name = name.into();
        node.input = inputs.to_vec();
        let outs: Vec<String> = match outputs {
            1 => vec![format!("{name}.out")],
            n => (0..n).map(|i| format!("{name}.out{i}")).collect(),
        };
        node.output = outs.clone();
        for attr in attrs {
            let mut a = AttributeProto::new();
            match attr {
                Attr::Int(key, v) => {
                    a.name = key.into();
                    a.type_ = AttributeType::INT.into();
                    a.i = v;
                }
                Attr::Ints(key, v) => {
                    a.name = key.into();
                    a.type_ = AttributeType::INTS.into();
                    a.ints = v;
                }
                Attr::Str(key, v) => {
                    a.name = key.into();
                    a.type_ = AttributeType::STRING.into();
                    a.s = v.as_bytes().to_vec().into();
                }
            }
            node.attribute.push(a);
        }
        self.proto.node.push(node);
        outs
    }

    /// The `ModelProto` bytes.
    pub(crate) fn finish(
        self,
        opset: i64,
        metadata: &[(String, String)],
        doc: &str,
    ) -> Result<Vec<u8>, Error> {
        let mut model = ModelProto::new();
        model.ir_version = IR_VERSION;
        model.producer_name = "gazegate".into();
        model.producer_version = env!("CARGO_PKG_VERSION").into();
        model.doc_string = format!(
            "YOLOv9 detector, {doc} = [N, 4 + nc, A]: xywh in input pixels, sigmoid class scores"
        );
        model.opset_import.push(Default::default());
        let op = model.opset_import.last_mut().expect("just pushed");
        op.domain = String::new();
        op.version = opset;
        for (k, v) in metadata {
            model.metadata_props.push(Default::default());
            let entry = model.metadata_props.last_mut().expect("just pushed");
            entry.key = k.clone();
            entry.value = v.clone();
        }
        model.graph = Some(self.proto).into();
        model.write_to_bytes().map_err(|e| Error::Export {
            reason: format!("serialising the ONNX model: {e}"),
        })
    }
}
