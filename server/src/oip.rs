//! A detector served elsewhere: a model on an Open Inference Protocol (KServe v2) server
//! (NVIDIA Triton, KServe, Seldon MLServer), called over gRPC
//! (`serve --detector oip://HOST:PORT --model-name NAME`). Frames are letterboxed here, as for
//! ONNX Runtime in process; the server runs the graph and returns the raw head, which the shared
//! post-processing decodes, so both paths give the same boxes for the same frames.
//!
//! At start the server's `ModelMetadata` is checked against the metadata of the exported ONNX
//! file the service is given (input size, classes): a mismatch is refused. A failed call is
//! [`Error::Unavailable`] (the service answers 503) and a late one [`Error::DeadlineExceeded`]
//! (504); readiness follows the server's `ServerReady` and `ModelReady`, polled every 500 ms,
//! and the channel reconnects by itself once the server is back.

use std::sync::{Arc, Mutex, Weak};
use std::time::Duration;

use gazegate_api::inference::grpc_inference_service_client::GrpcInferenceServiceClient;
use gazegate_api::inference::model_infer_request::{InferInputTensor, InferRequestedOutputTensor};
use gazegate_api::inference::model_metadata_response::TensorMetadata;
use gazegate_api::inference::{
    ModelInferRequest, ModelInferResponse, ModelMetadataRequest, ModelReadyRequest,
    ServerReadyRequest,
};
use gazegate_infer::{Detect, Error, HeadShape, ModelMeta, Readiness};
use serde::{Deserialize, Serialize};
use tonic::transport::{Channel, Endpoint};

/// How often readiness is asked of the remote server.
const POLL: Duration = Duration::from_millis(500);

/// A model on an Open Inference Protocol server (the TOML's `[detector.remote]`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemoteModel {
    /// `oip://HOST:PORT`: the server's gRPC address (plain HTTP/2: keep it on loopback or a
    /// trusted network).
    pub url: String,
    /// The model's name on that server.
    pub model_name: String,
    /// Its version; empty for the server's choice.
    #[serde(default)]
    pub model_version: String,
    /// Longest wait for one call, milliseconds (a late answer is a 504). Default 1000: below
    /// the service's `request_timeout_ms`, so a hung server is told from a full queue.
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: u64,
}

fn default_timeout_ms() -> u64 {
    RemoteModel::DEFAULT_TIMEOUT_MS
}

impl RemoteModel {
    /// [`RemoteModel::timeout_ms`]'s default.
    pub const DEFAULT_TIMEOUT_MS: u64 = 1000;

    /// The `HOST:PORT` of [`RemoteModel::url`], or what is wrong with it.
    pub fn authority(&self) -> Result<&str, String> {
        let rest = self
            .url
            .strip_prefix("oip://")
            .ok_or_else(|| format!("{:?} does not start with oip://", self.url))?;
        let rest = rest.strip_suffix('/').unwrap_or(rest);
        match rest.rsplit_once(':') {
            Some((host, port)) if !host.is_empty() && port.parse::<u16>().is_ok() => Ok(rest),
            _ => Err(format!("{:?} is not oip://HOST:PORT", self.url)),
        }
    }
}

/// The element type of the model's tensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Element {
    Fp32,
    Fp16,
}

impl Element {
    fn parse(datatype: &str) -> Option<Self> {
        match datatype {
            "FP32" => Some(Self::Fp32),
            "FP16" => Some(Self::Fp16),
            _ => None,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Self::Fp32 => "FP32",
            Self::Fp16 => "FP16",
        }
    }

    /// Bytes per value.
    fn width(self) -> usize {
        match self {
            Self::Fp32 => 4,
            Self::Fp16 => 2,
        }
    }

    /// Little-endian bytes of `values` in this type.
    fn encode(self, values: &[f32]) -> Vec<u8> {
        match self {
            Self::Fp32 => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            Self::Fp16 => values
                .iter()
                .flat_map(|v| half::f16::from_f32(*v).to_le_bytes())
                .collect(),
        }
    }

    /// Values from little-endian bytes of this type.
    fn decode(self, bytes: &[u8]) -> Result<Vec<f32>, String> {
        if !bytes.len().is_multiple_of(self.width()) {
            return Err(format!(
                "{} raw bytes are not a whole number of {} values",
                bytes.len(),
                self.name()
            ));
        }
        Ok(match self {
            Self::Fp32 => bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            Self::Fp16 => bytes
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
        })
    }
}

/// What the remote model takes and gives, as checked at start.
#[derive(Debug, Clone)]
struct Tensors {
    input: String,
    output: String,
    element: Element,
    /// A batch size the model is fixed to (`None`: any).
    batch: Option<usize>,
    rows: usize,
}

/// The connection shared by the copies of one remote model, and what it last heard.
struct Link {
    client: GrpcInferenceServiceClient<Channel>,
    runtime: tokio::runtime::Handle,
    target: RemoteModel,
    timeout: Duration,
    /// `None` when ready, else why not.
    down: Mutex<Option<String>>,
}

impl Link {
    fn set_down(&self, why: Option<String>) {
        *self.down.lock().unwrap_or_else(|p| p.into_inner()) = why;
    }

    fn unavailable(&self, reason: impl Into<String>) -> Error {
        let reason = reason.into();
        self.set_down(Some(reason.clone()));
        Error::Unavailable {
            endpoint: self.target.url.clone(),
            reason,
        }
    }

    fn late(&self) -> Error {
        Error::DeadlineExceeded {
            endpoint: self.target.url.clone(),
            timeout_ms: self.timeout.as_millis() as u64,
        }
    }

    /// Whether server and model say they are ready, within the deadline.
    async fn ask_ready(&self) -> Option<String> {
        let mut client = self.client.clone();
        let model = ModelReadyRequest {
            name: self.target.model_name.clone(),
            version: self.target.model_version.clone(),
        };
        let asked = tokio::time::timeout(self.timeout, async {
            let server = client
                .server_ready(ServerReadyRequest {})
                .await?
                .into_inner();
            let model = client.model_ready(model).await?.into_inner();
            Ok::<_, tonic::Status>((server.ready, model.ready))
        })
        .await;
        match asked {
            Err(_) => Some(format!("no readiness answer within {:?}", self.timeout)),
            Ok(Err(status)) => Some(status_text(&status)),
            Ok(Ok((false, _))) => Some("the server is not ready".into()),
            Ok(Ok((true, false))) => {
                Some(format!("model {:?} is not ready", self.target.model_name))
            }
            Ok(Ok((true, true))) => None,
        }
    }

    /// One `ModelInfer` call, within the deadline.
    fn infer(&self, request: ModelInferRequest) -> Result<ModelInferResponse, Error> {
        let mut client = self.client.clone();
        let mut request = tonic::Request::new(request);
        request.set_timeout(self.timeout);
        let started = std::time::Instant::now();
        let answer = self.runtime.block_on(async {
            tokio::time::timeout(self.timeout, client.model_infer(request)).await
        });
        // tonic ends a call past its `grpc-timeout` as Cancelled ("Timeout expired").
        let late = |s: &tonic::Status| {
            s.code() == tonic::Code::DeadlineExceeded
                || (s.code() == tonic::Code::Cancelled && started.elapsed() >= self.timeout)
        };
        match answer {
            Err(_) => Err(self.late()),
            Ok(Err(status)) if late(&status) => Err(self.late()),
            Ok(Err(status)) => Err(self.unavailable(status_text(&status))),
            Ok(Ok(response)) => Ok(response.into_inner()),
        }
    }
}

impl Readiness for Link {
    fn check(&self) -> Result<(), String> {
        match &*self.down.lock().unwrap_or_else(|p| p.into_inner()) {
            None => Ok(()),
            Some(why) => Err(format!("{}: {why}", self.target.url)),
        }
    }
}

fn status_text(status: &tonic::Status) -> String {
    format!("{:?}: {}", status.code(), status.message())
}

/// Keep [`Link::down`] current until the link is dropped.
async fn poll_readiness(link: Weak<Link>) {
    let mut tick = tokio::time::interval(POLL);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        let Some(link) = link.upgrade() else { break };
        let why = link.ask_ready().await;
        link.set_down(why);
    }
}

/// One copy of a remote model: a worker thread's handle on the shared link.
pub struct OipDetector {
    link: Arc<Link>,
    meta: ModelMeta,
    tensors: Tensors,
}

/// Connect to `target`, check that its model is the one `local` describes (the exported ONNX
/// file's metadata) and return `instances` copies sharing one connection (each copy keeps one
/// call in flight). Must be called inside a Tokio runtime, which then carries the calls.
pub async fn oip_instances(
    target: &RemoteModel,
    local: ModelMeta,
    instances: usize,
) -> crate::Result<Vec<Box<dyn Detect>>> {
    let timeout = Duration::from_millis(target.timeout_ms.max(1));
    let refuse = |message: String| crate::Error::Detector(format!("{}: {message}", target.url));
    let authority = target.authority().map_err(|m| crate::Error::Config {
        name: "detector.remote.url",
        message: m,
    })?;
    let channel = Endpoint::from_shared(format!("http://{authority}"))
        .map_err(|e| refuse(e.to_string()))?
        .connect_timeout(timeout)
        .tcp_nodelay(true)
        .connect_lazy();
    let link = Arc::new(Link {
        client: GrpcInferenceServiceClient::new(channel).max_decoding_message_size(256 << 20),
        runtime: tokio::runtime::Handle::current(),
        target: target.clone(),
        timeout,
        down: Mutex::new(None),
    });
    if let Some(why) = link.ask_ready().await {
        return Err(refuse(format!("not ready: {why}")));
    }
    let metadata = tokio::time::timeout(
        timeout,
        link.client.clone().model_metadata(ModelMetadataRequest {
            name: target.model_name.clone(),
            version: target.model_version.clone(),
        }),
    )
    .await
    .map_err(|_| refuse("no ModelMetadata answer in time".into()))?
    .map_err(|s| refuse(format!("ModelMetadata: {}", status_text(&s))))?
    .into_inner();
    let tensors = check_metadata(&metadata.inputs, &metadata.outputs, &local)
        .map_err(|m| refuse(format!("model {:?} {m}", target.model_name)))?;
    tokio::spawn(poll_readiness(Arc::downgrade(&link)));
    let mut meta = local;
    meta.name = target.model_name.clone();
    Ok((0..instances.max(1))
        .map(|_| {
            Box::new(OipDetector {
                link: Arc::clone(&link),
                meta: meta.clone(),
                tensors: tensors.clone(),
            }) as Box<dyn Detect>
        })
        .collect())
}

/// The remote model's tensors if they fit `local` (one `[N, 3, H, W]` input of the local input
/// size, a `[N, 4 + nc, A]` output of the local class count, FP32 or FP16), else what differs.
fn check_metadata(
    inputs: &[TensorMetadata],
    outputs: &[TensorMetadata],
    local: &ModelMeta,
) -> Result<Tensors, String> {
    let [input] = inputs else {
        return Err(format!(
            "has {} inputs; the detector takes one",
            inputs.len()
        ));
    };
    let output = outputs
        .iter()
        .find(|o| o.name == "output0")
        .or(outputs.first())
        .ok_or("has no outputs")?;
    let element = Element::parse(&input.datatype).ok_or_else(|| {
        format!(
            "input {:?} is {}, not FP32 or FP16",
            input.name, input.datatype
        )
    })?;
    if output.datatype != input.datatype {
        return Err(format!(
            "output {:?} is {} but its input is {}",
            output.name, output.datatype, input.datatype
        ));
    }
    let (w, h) = local.input_size;
    let fits = |dim: i64, want: u32| dim == -1 || dim == i64::from(want);
    match input.shape[..] {
        [_, 3, ih, iw] if fits(ih, h) && fits(iw, w) => {}
        _ => {
            return Err(format!(
                "input {:?} has shape {:?}; the exported model takes [N, 3, {h}, {w}]",
                input.name, input.shape
            ));
        }
    }
    let rows = 4 + local.classes();
    match output.shape[..] {
        [_, r, _] if r == -1 || r == rows as i64 => {}
        _ => {
            return Err(format!(
                "output {:?} has shape {:?}; the exported model gives [N, {rows}, A] ({} classes)",
                output.name,
                output.shape,
                local.classes()
            ));
        }
    }
    Ok(Tensors {
        input: input.name.clone(),
        output: output.name.clone(),
        element,
        batch: usize::try_from(input.shape[0]).ok().filter(|&b| b > 0),
        rows,
    })
}

impl OipDetector {
    /// One call on `n` images (at most the model's fixed batch, padded up to it).
    fn call(&self, input: &[f32], n: usize) -> Result<(Vec<f32>, HeadShape), Error> {
        let t = &self.tensors;
        let (w, h) = self.meta.input_size;
        let per_image = 3 * (w * h) as usize;
        let sent = t.batch.unwrap_or(n);
        let mut raw = t.element.encode(input);
        // 0.0 is all-zero bytes in both widths: the frames padding a fixed batch are blank.
        raw.resize(sent * per_image * t.element.width(), 0);
        let request = ModelInferRequest {
            model_name: self.link.target.model_name.clone(),
            model_version: self.link.target.model_version.clone(),
            inputs: vec![InferInputTensor {
                name: t.input.clone(),
                datatype: t.element.name().into(),
                shape: vec![sent as i64, 3, i64::from(h), i64::from(w)],
                ..Default::default()
            }],
            outputs: vec![InferRequestedOutputTensor {
                name: t.output.clone(),
                ..Default::default()
            }],
            raw_input_contents: vec![raw],
            ..Default::default()
        };
        let response = self.link.infer(request)?;
        let bad = |m: String| self.link.unavailable(format!("ModelInfer answer: {m}"));
        let (head, shape) = decode_output(&response, t).map_err(bad)?;
        let [rows_n, rows, anchors] = shape;
        if rows_n != sent || rows != t.rows {
            return Err(bad(format!(
                "output shape {shape:?}, expected [{sent}, {}, A]",
                t.rows
            )));
        }
        let head_shape = HeadShape {
            classes: rows - 4,
            anchors,
        };
        Ok((head[..n * head_shape.len()].to_vec(), head_shape))
    }
}

/// The values and `[N, rows, A]` shape of the output `t.output` of `response`, from its raw
/// bytes or its typed contents.
fn decode_output(
    response: &ModelInferResponse,
    t: &Tensors,
) -> Result<(Vec<f32>, [usize; 3]), String> {
    let (index, out) = response
        .outputs
        .iter()
        .enumerate()
        .find(|(_, o)| o.name == t.output)
        .ok_or_else(|| format!("no output {:?}", t.output))?;
    let shape: Vec<usize> = out
        .shape
        .iter()
        .map(|&d| usize::try_from(d).map_err(|_| format!("output dimension {d}")))
        .collect::<Result<_, _>>()?;
    let [n, rows, anchors] = shape[..] else {
        return Err(format!(
            "output shape {:?} is not [N, 4 + nc, A]",
            out.shape
        ));
    };
    let values = match (response.raw_output_contents.get(index), &out.contents) {
        (Some(raw), _) => Element::parse(&out.datatype)
            .ok_or_else(|| format!("output datatype {}", out.datatype))?
            .decode(raw)?,
        (None, Some(c)) if !c.fp32_contents.is_empty() => c.fp32_contents.clone(),
        _ => return Err("the output carries no values".into()),
    };
    if values.len() != n * rows * anchors {
        return Err(format!("{} values for shape {:?}", values.len(), out.shape));
    }
    Ok((values, [n, rows, anchors]))
}

impl Detect for OipDetector {
    fn meta(&self) -> ModelMeta {
        self.meta.clone()
    }

    fn describe(&self) -> String {
        format!(
            "{} model {:?} ({} classes, input {}x{})",
            self.link.target.url,
            self.link.target.model_name,
            self.meta.classes(),
            self.meta.input_size.0,
            self.meta.input_size.1
        )
    }

    fn readiness(&self) -> Option<Arc<dyn Readiness>> {
        Some(Arc::clone(&self.link) as Arc<dyn Readiness>)
    }

    fn head(&mut self, input: &[f32], n: usize) -> Result<(Vec<f32>, HeadShape), Error> {
        let per_image = 3 * (self.meta.input_size.0 * self.meta.input_size.1) as usize;
        if input.len() != n * per_image {
            return Err(Error::InputSize {
                expected: n * per_image,
                got: input.len(),
            });
        }
        // A model fixed to one batch size takes the frames in chunks of it.
        let chunk = self.tensors.batch.unwrap_or(n.max(1));
        let mut head = Vec::new();
        let mut shape = None;
        for start in (0..n).step_by(chunk) {
            let take = chunk.min(n - start);
            let (values, s) =
                self.call(&input[start * per_image..(start + take) * per_image], take)?;
            head.extend(values);
            shape = Some(s);
        }
        shape.map(|s| (head, s)).ok_or(Error::InputSize {
            expected: per_image,
            got: 0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tensor(name: &str, datatype: &str, shape: &[i64]) -> TensorMetadata {
        TensorMetadata {
            name: name.into(),
            datatype: datatype.into(),
            shape: shape.to_vec(),
        }
    }

    #[test]
    fn the_url_must_be_oip_host_port() {
        let at = |url: &str| RemoteModel {
            url: url.into(),
            model_name: "m".into(),
            model_version: String::new(),
            timeout_ms: 1000,
        };
        assert_eq!(at("oip://127.0.0.1:8001").authority(), Ok("127.0.0.1:8001"));
        assert_eq!(at("oip://triton:8001/").authority(), Ok("triton:8001"));
        for bad in [
            "http://127.0.0.1:8001",
            "oip://127.0.0.1",
            "oip://:80",
            "oip://h:x",
        ] {
            assert!(at(bad).authority().is_err(), "{bad}");
        }
    }

    #[test]
    fn metadata_that_differs_from_the_export_is_refused_naming_the_tensor() {
        let local = ModelMeta::square("m", 256, 2);
        let ok = check_metadata(
            &[tensor("images", "FP32", &[-1, 3, 256, 256])],
            &[tensor("output0", "FP32", &[-1, 6, 1344])],
            &local,
        )
        .unwrap();
        assert_eq!((ok.batch, ok.rows, ok.element), (None, 6, Element::Fp32));
        let fixed = check_metadata(
            &[tensor("x", "FP16", &[1, 3, 256, 256])],
            &[tensor("y", "FP16", &[1, 6, 1344])],
            &local,
        )
        .unwrap();
        assert_eq!((fixed.batch, fixed.element), (Some(1), Element::Fp16));
        let refused = |inputs: &[TensorMetadata], outputs: &[TensorMetadata], says: &str| {
            let e = check_metadata(inputs, outputs, &local).unwrap_err();
            assert!(e.contains(says), "{e}");
        };
        let out = [tensor("output0", "FP32", &[-1, 6, 1344])];
        refused(
            &[tensor("images", "FP32", &[-1, 3, 320, 320])],
            &out,
            "[N, 3, 256, 256]",
        );
        refused(
            &[tensor("images", "INT8", &[-1, 3, 256, 256])],
            &out,
            "not FP32 or FP16",
        );
        refused(&[], &out, "has 0 inputs");
        refused(
            &[tensor("images", "FP32", &[-1, 3, 256, 256])],
            &[tensor("output0", "FP32", &[-1, 84, 1344])],
            "2 classes",
        );
    }

    #[test]
    fn raw_values_round_trip_in_both_widths() {
        let v = [0.0f32, 1.5, -2.25, 1024.0];
        for e in [Element::Fp32, Element::Fp16] {
            assert_eq!(e.decode(&e.encode(&v)).unwrap(), v);
        }
        assert!(Element::Fp32.decode(&[0, 1, 2]).is_err());
    }
}
