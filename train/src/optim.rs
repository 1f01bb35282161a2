//! The optimizer, written over the module's parameters (a [`ModuleMapper`]) because the recipe
//! needs what Burn's optimizers cannot express together: three parameter groups with their own
//! learning rate and weight decay, a momentum that changes during warmup, and gradient clipping
//! by the *global* norm (Burn clips each tensor on its own).
//!
//! Groups (Ultralytics `build_optimizer`, yolov9.md §6.2):
//! - bias: every `bias` and BatchNorm `beta`, no weight decay (warmup lr starts at 0.1);
//! - BatchNorm weights (`gamma`): no weight decay;
//! - all other weights (conv kernels): weight decay `5e-4 · batch · accumulate / 64`.
//!
//! Update rules (PyTorch `torch.optim.SGD` with dampening 0 and Nesterov, `torch.optim.AdamW`):
//!
//! ```text
//! SGD:   d = g + λ·p;  b = μ·b + d (b = d on the first step);  d = d + μ·b;  p = p − η·d
//! AdamW: p = p·(1 − η·λ);  m = β1·m + (1 − β1)·g;  v = β2·v + (1 − β2)·g²
//!        p = p − η/(1 − β1^t) · m / (√v/√(1 − β2^t) + 1e-8)
//! ```
//! Gradients are first scaled by `min(1, 10 / (‖g‖₂ + 1e-6))` over all trainable tensors
//! (`torch.nn.utils.clip_grad_norm_(max_norm=10)`).

use std::collections::{BTreeMap, HashMap};

use burn::module::{ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::prelude::*;
use burn::tensor::Gradients;
use rayon::prelude::*;

/// Gradients by parameter, flattened, on the inner (non-autodiff) device: what one backward pass
/// gives, or the sum over an accumulation window.
#[derive(Debug, Clone, Default)]
pub struct Grads {
    map: HashMap<ParamId, Tensor<1>>,
}

impl Grads {
    /// Take the parameters' gradients out of a backward pass.
    pub fn from_backward<M: Module>(mut grads: Gradients, module: &M) -> Self {
        struct Take<'a> {
            grads: &'a mut Gradients,
            map: HashMap<ParamId, Tensor<1>>,
        }
        impl ModuleVisitor for Take<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                if let Some(g) = param.val().grad_remove(self.grads) {
                    let n = g.dims().iter().product::<usize>();
                    self.map.insert(param.id, g.reshape([n]));
                }
            }
        }
        let mut t = Take {
            grads: &mut grads,
            map: HashMap::new(),
        };
        module.visit(&mut t);
        Self { map: t.map }
    }

    /// Add another set parameter by parameter (gradient accumulation).
    pub fn accumulate(mut self, other: Grads) -> Self {
        for (id, g) in other.map {
            let sum = match self.map.remove(&id) {
                Some(a) => a + g,
                None => g,
            };
            self.map.insert(id, sum);
        }
        self
    }

    /// Number of parameters with a gradient.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether no parameter has a gradient.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }
}

/// Which update rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// SGD with Nesterov momentum, dampening 0.
    Sgd,
    /// AdamW (decoupled weight decay), β = (momentum, 0.999).
    AdamW,
}

/// What the user asked for (`--optimizer`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerChoice {
    /// Ultralytics' `optimizer=auto` rule (see [`resolve`]).
    Auto,
    /// SGD.
    Sgd,
    /// AdamW.
    AdamW,
}

/// The optimizer actually used, after the `auto` rule.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Resolved {
    /// Update rule.
    pub kind: OptimizerKind,
    /// Initial learning rate.
    pub lr0: f64,
    /// Momentum (SGD) or β1 (AdamW).
    pub momentum: f64,
    /// Bias learning rate at the start of warmup.
    pub warmup_bias_lr: f64,
}

/// Ultralytics `optimizer=auto`: SGD (lr 0.01, momentum 0.9) when the run has more than 10 000
/// iterations, counted as `ceil(images / max(batch, 64)) · epochs`; otherwise AdamW with
/// `lr = round(0.002 · 5 / (4 + nc), 6)` and momentum 0.9. Either way the warmup bias lr is 0.
/// Explicit choices keep `lr0`, `momentum` and `warmup_bias_lr` as given.
// The inputs of Ultralytics' `build_optimizer`, one for one, so the rule reads as theirs does.
#[allow(clippy::too_many_arguments)]
pub fn resolve(
    choice: OptimizerChoice,
    lr0: f64,
    momentum: f64,
    warmup_bias_lr: f64,
    nc: usize,
    images: usize,
    batch: usize,
    epochs: usize,
) -> Resolved {
    match choice {
        OptimizerChoice::Sgd => Resolved {
            kind: OptimizerKind::Sgd,
            lr0,
            momentum,
            warmup_bias_lr,
        },
        OptimizerChoice::AdamW => Resolved {
            kind: OptimizerKind::AdamW,
            lr0,
            momentum,
            warmup_bias_lr,
        },
        OptimizerChoice::Auto => {
            let iterations = images.div_ceil(batch.max(64)) * epochs;
            if iterations > 10_000 {
                Resolved {
                    kind: OptimizerKind::Sgd,
                    lr0: 0.01,
                    momentum: 0.9,
                    warmup_bias_lr: 0.0,
                }
            } else {
                let lr = (0.002 * 5.0 / (4.0 + nc as f64) * 1e6).round() / 1e6;
                Resolved {
                    kind: OptimizerKind::AdamW,
                    lr0: lr,
                    momentum: 0.9,
                    warmup_bias_lr: 0.0,
                }
            }
        }
    }
}

/// The parameter group of a parameter, from its module path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Group {
    /// Biases and BatchNorm shifts: no decay, own warmup lr.
    Bias = 0,
    /// BatchNorm scales: no decay.
    NormWeight = 1,
    /// Convolution kernels: decay.
    Weight = 2,
}

impl Group {
    /// Every group, by index.
    pub const ALL: [Group; 3] = [Group::Bias, Group::NormWeight, Group::Weight];

    /// Classify by the last path component (`bias`, `beta`, `gamma`, anything else).
    pub fn of(path: &str) -> Group {
        match path.rsplit('.').next().unwrap_or("") {
            "bias" | "beta" => Group::Bias,
            "gamma" => Group::NormWeight,
            _ => Group::Weight,
        }
    }
}

/// Whether a parameter path lies in the first `freeze` layers (`model.<i>.…`, i < freeze).
pub fn is_frozen(path: &str, freeze: usize) -> bool {
    let mut parts = path.split('.');
    parts.next() == Some("model")
        && parts
            .next()
            .and_then(|i| i.parse::<usize>().ok())
            .is_some_and(|i| i < freeze)
}

/// Per-step settings handed to [`Optimizer::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepParams {
    /// Bias-group learning rate.
    pub bias_lr: f64,
    /// Weight-group learning rate.
    pub weight_lr: f64,
    /// SGD momentum (ignored by AdamW, whose β1 is fixed).
    pub momentum: f64,
}

/// Optimizer state of one parameter group, flat over its parameters in `layout` order, on the
/// host.
#[derive(Debug, Clone)]
struct GroupState {
    /// `(path, length)` of each parameter, in order.
    layout: Vec<(String, usize)>,
    /// SGD momentum buffer or AdamW first moment.
    m: Vec<f32>,
    /// AdamW second moment (empty for SGD).
    v: Vec<f32>,
}

/// One parameter's state as host arrays (a checkpoint's form), `None` where never written.
type HostSlot = (Option<Vec<f32>>, Option<Vec<f32>>);

/// The optimizer with its state: per parameter group, the momentum buffers of all its parameters
/// as one flat host array, so that a step is one fused pass over each group, in parallel, instead
/// of a dozen tensor operations per parameter (over a thousand parameters in yolov9-t). The
/// values and gradients come to the host for it, once per accumulation window.
#[derive(Debug, Clone)]
pub struct Optimizer {
    /// Update rule.
    pub kind: OptimizerKind,
    /// Decay of the weight group (already scaled by `batch · accumulate / nbs`).
    pub weight_decay: f64,
    /// AdamW β1 (the resolved momentum).
    pub beta1: f64,
    /// Layers `model.0 … model.{freeze−1}` are not updated.
    pub freeze: usize,
    /// Global gradient-norm limit.
    pub max_grad_norm: f64,
    /// Optimizer steps taken.
    pub steps: u64,
    /// By [`Group`] index.
    groups: [Option<GroupState>; 3],
    /// State by parameter path not in a group's flat form yet: loaded from a checkpoint, or left
    /// by a parameter that had no gradient in the last step.
    loose: BTreeMap<String, HostSlot>,
}

/// What a step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    /// Parameters updated.
    pub updated: usize,
}

impl Optimizer {
    /// A fresh optimizer.
    pub fn new(
        kind: OptimizerKind,
        weight_decay: f64,
        beta1: f64,
        freeze: usize,
        max_grad_norm: f64,
    ) -> Self {
        Self {
            kind,
            weight_decay,
            beta1,
            freeze,
            max_grad_norm,
            steps: 0,
            groups: [None, None, None],
            loose: BTreeMap::new(),
        }
    }

    /// Apply one update to `module` from accumulated `grads`.
    pub fn step<M: Module>(
        &mut self,
        module: M,
        mut grads: Grads,
        params: StepParams,
    ) -> (M, StepReport) {
        let mut members = Members {
            grads: &mut grads,
            path: Vec::new(),
            freeze: self.freeze,
            groups: [Vec::new(), Vec::new(), Vec::new()],
        };
        module.visit(&mut members);
        // Each group's values and gradients as one host array.
        let flat: Vec<Option<Flat>> = members
            .groups
            .iter()
            .map(|ms| {
                (!ms.is_empty()).then(|| {
                    let p = Tensor::cat(ms.iter().map(|m| m.p.clone()).collect(), 0);
                    let g = Tensor::cat(ms.iter().map(|m| m.g.clone()).collect(), 0);
                    Flat {
                        device: p.device(),
                        p: host(p),
                        g: host(g),
                    }
                })
            })
            .collect();
        let sum_sq: f64 = flat.iter().flatten().map(|f| sum_squares(&f.g)).sum();
        let grad_norm = sum_sq.sqrt() as f32;
        let clip = (self.max_grad_norm / (grad_norm as f64 + 1e-6)).min(1.0);
        self.steps += 1;
        let mut new_values = HashMap::new();
        for (gi, (ms, flat)) in members.groups.iter().zip(flat).enumerate() {
            let Some(Flat { device, mut p, g }) = flat else {
                continue;
            };
            let layout: Vec<(String, usize)> = ms.iter().map(|m| (m.path.clone(), m.len)).collect();
            let mut state = self.take_state(gi, layout);
            self.update(Group::ALL[gi], &mut p, &g, clip, &mut state, params);
            let n = p.len();
            let p = Tensor::<1>::from_data(TensorData::new(p, [n]), &device);
            let mut offset = 0;
            for m in ms {
                new_values.insert(m.id, p.clone().narrow(0, offset, m.len));
                offset += m.len;
            }
            self.groups[gi] = Some(state);
        }
        let updated = new_values.len();
        let module = module.map(&mut Replace { new_values });
        (module, StepReport { grad_norm, updated })
    }

    /// The state as named host tensors (`<path>.m`, `<path>.v`) plus the step count.
    pub fn state(&self) -> Vec<(String, Vec<f32>)> {
        let mut by_path = self.loose.clone();
        for state in self.groups.iter().flatten() {
            by_path.extend(state.by_path());
        }
        let mut out = Vec::new();
        for (path, (m, v)) in by_path {
            out.extend(m.map(|m| (format!("{path}.m"), m)));
            out.extend(v.map(|v| (format!("{path}.v"), v)));
        }
        out
    }

    /// Restore state written by [`Optimizer::state`].
    pub fn load_state(&mut self, steps: u64, tensors: Vec<(String, Vec<f32>)>) {
        self.steps = steps;
        self.groups = [None, None, None];
        self.loose.clear();
        for (name, values) in tensors {
            if let Some(path) = name.strip_suffix(".m") {
                self.loose.entry(path.to_string()).or_default().0 = Some(values);
            } else if let Some(path) = name.strip_suffix(".v") {
                self.loose.entry(path.to_string()).or_default().1 = Some(values);
            }
        }
    }

    /// Group `gi`'s state laid out as `layout`: the kept one when the layout is unchanged, else
    /// rebuilt parameter by parameter (zeros for a parameter without state: a first step).
    fn take_state(&mut self, gi: usize, layout: Vec<(String, usize)>) -> GroupState {
        if let Some(state) = self.groups[gi].take() {
            if state.layout == layout {
                return state;
            }
            self.loose.extend(state.by_path());
        }
        let adam = self.kind == OptimizerKind::AdamW;
        let (mut m, mut v) = (Vec::new(), Vec::new());
        for (path, n) in &layout {
            let (pm, pv) = self.loose.remove(path).unwrap_or_default();
            let fits = |x: Option<Vec<f32>>| x.filter(|x| x.len() == *n).unwrap_or(vec![0.0; *n]);
            m.extend(fits(pm));
            if adam {
                v.extend(fits(pv));
            }
        }
        GroupState { layout, m, v }
    }

    /// One group's update, in place, over its flat values `p` and gradients `g` (scaled by
    /// `clip` first): one pass per element, chunks in parallel.
    fn update(
        &self,
        group: Group,
        p: &mut [f32],
        g: &[f32],
        clip: f64,
        state: &mut GroupState,
        params: StepParams,
    ) {
        let lr = match group {
            Group::Bias => params.bias_lr,
            _ => params.weight_lr,
        } as f32;
        let decay = if group == Group::Weight {
            self.weight_decay as f32
        } else {
            0.0
        };
        let clip = clip as f32;
        let chunks = p
            .par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .zip(state.m.par_chunks_mut(CHUNK));
        match self.kind {
            OptimizerKind::Sgd => {
                let mu = params.momentum as f32;
                chunks.for_each(|((p, g), m)| {
                    for ((p, &g), b) in p.iter_mut().zip(g).zip(m) {
                        let d = g * clip + *p * decay;
                        // A fresh buffer is zeros, so the first step's `b = d` needs no branch.
                        *b = mu * *b + d;
                        *p -= lr * (d + mu * *b);
                    }
                });
            }
            OptimizerKind::AdamW => {
                let (b1, b2, eps) = (self.beta1, 0.999f64, 1e-8f32);
                let t = self.steps as i32;
                let step = (lr as f64 / (1.0 - b1.powi(t))) as f32;
                let root_bc2 = (1.0 - b2.powi(t)).sqrt() as f32;
                let (b1, b2) = (b1 as f32, b2 as f32);
                let shrink = 1.0 - lr * decay;
                chunks
                    .zip(state.v.par_chunks_mut(CHUNK))
                    .for_each(|(((p, g), m), v)| {
                        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m).zip(v) {
                            let g = g * clip;
                            *m = b1 * *m + (1.0 - b1) * g;
                            *v = b2 * *v + (1.0 - b2) * g * g;
                            *p = *p * shrink - step * *m / (v.sqrt() / root_bc2 + eps);
                        }
                    });
            }
        }
    }
}

/// Elements per parallel chunk of an update.
const CHUNK: usize = 1 << 15;

/// `Σ g²` in `f64`, chunks in parallel.
fn sum_squares(g: &[f32]) -> f64 {
    g.par_chunks(CHUNK)
        .map(|c| c.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>())
        .sum()
}

impl GroupState {
    /// The state split by parameter path.
    fn by_path(&self) -> Vec<(String, HostSlot)> {
        let mut offset = 0;
        let mut out = Vec::new();
        for (path, n) in &self.layout {
            let at = offset..offset + n;
            let v = (!self.v.is_empty()).then(|| self.v[at.clone()].to_vec());
            out.push((path.clone(), (Some(self.m[at].to_vec()), v)));
            offset += n;
        }
        out
    }
}

fn host(t: Tensor<1>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 state")
}

/// One group's values and gradients, concatenated on the host, and the device they came from.
struct Flat {
    device: Device,
    p: Vec<f32>,
    g: Vec<f32>,
}

/// A trainable parameter with a gradient, flattened.
struct Member {
    id: ParamId,
    path: String,
    len: usize,
    /// The value (inner device).
    p: Tensor<1>,
    g: Tensor<1>,
}

/// Takes the gradient of every trainable parameter out of `grads`, by group, in visiting order.
struct Members<'a> {
    grads: &'a mut Grads,
    path: Vec<String>,
    freeze: usize,
    groups: [Vec<Member>; 3],
}

impl ModuleVisitor for Members<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let path = self.path.join(".");
        if is_frozen(&path, self.freeze) {
            return;
        }
        let Some(g) = self.grads.map.remove(&param.id) else {
            return;
        };
        let t = param.val();
        let len = t.dims().iter().product();
        let inner = if t.device().is_autodiff() {
            t.inner()
        } else {
            t
        };
        let group = Group::of(&path) as usize;
        self.groups[group].push(Member {
            id: param.id,
            path,
            len,
            p: inner.reshape([len]),
            g,
        });
    }
}

/// Puts the updated values (flat, inner device) in place of their parameters.
struct Replace {
    new_values: HashMap<ParamId, Tensor<1>>,
}

impl ModuleMapper for Replace {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let Some(value) = self.new_values.remove(&id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let require_grad = tensor.is_require_grad();
        let mut out = Tensor::from_inner(value.reshape(tensor.dims()));
        if require_grad {
            out = out.require_grad();
        }
        Param::from_mapped_value(id, out, mapper)
    }
}

/// Gradients as named host arrays (to save an unfinished accumulation with a checkpoint).
pub fn grads_to_host<M: Module>(module: &M, grads: &Grads) -> Vec<(String, Vec<f32>)> {
    parameter_paths(module)
        .into_iter()
        .filter_map(|(id, path)| {
            grads.map.get(&id).map(|g| {
                (
                    path,
                    g.clone()
                        .into_data()
                        .convert::<f32>()
                        .try_into_vec::<f32>()
                        .expect("f32 grads"),
                )
            })
        })
        .collect()
}

/// Gradients from named host arrays written by [`grads_to_host`], on `device` (inner).
pub fn grads_from_host<M: Module>(
    module: &M,
    tensors: &[(String, Vec<f32>)],
    device: &Device,
) -> Grads {
    let by_path: HashMap<&str, &Vec<f32>> = tensors.iter().map(|(p, v)| (p.as_str(), v)).collect();
    let map = parameter_paths(module)
        .into_iter()
        .filter_map(|(id, path)| {
            by_path
                .get(path.as_str())
                .map(|v| (id, Tensor::<1>::from_floats(v.as_slice(), device)))
        })
        .collect();
    Grads { map }
}

/// The module path of every float tensor the module visits (parameters, then also BatchNorm
/// running statistics), in visiting order.
pub fn parameter_paths<M: Module>(module: &M) -> Vec<(ParamId, String)> {
    struct Paths {
        path: Vec<String>,
        out: Vec<(ParamId, String)>,
    }
    impl ModuleVisitor for Paths {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.out.push((param.id, self.path.join(".")));
        }
    }
    let mut v = Paths {
        path: Vec::new(),
        out: Vec::new(),
    };
    module.visit(&mut v);
    v.out
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::conv::{Conv2d, Conv2dConfig};
    use burn::nn::{BatchNorm, BatchNormConfig};

    #[derive(Module, Debug)]
    struct Tiny {
        conv: Conv2d,
        bn: BatchNorm,
    }

    fn tiny(device: &Device) -> Tiny {
        let mut conv = Conv2dConfig::new([1, 1], [1, 1]).init(device);
        conv.weight = Param::from_tensor(Tensor::<4>::from_floats([[[[2.0]]]], device));
        conv.bias = Some(Param::from_tensor(Tensor::<1>::from_floats([0.5], device)));
        Tiny {
            conv,
            bn: BatchNormConfig::new(1).init(device),
        }
    }

    fn value<const D: usize>(t: &Param<Tensor<D>>) -> f32 {
        t.val()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()[0]
    }

    /// Gradients of `sum(conv(x) · k)` for a 1×1 input x = 1: dW = k, db = k.
    fn grads_of(model: &Tiny, k: f32, device: &Device) -> Grads {
        let x = Tensor::<4>::ones([1, 1, 1, 1], device);
        let loss = (model.conv.forward(x) * k).sum();
        Grads::from_backward(loss.backward(), model)
    }

    #[test]
    fn groups_follow_the_parameter_names() {
        let device = Device::flex();
        let paths: Vec<String> = parameter_paths(&tiny(&device))
            .into_iter()
            .map(|(_, p)| p)
            .collect();
        // BatchNorm running statistics are visited too (they never get a gradient, so the
        // optimizer leaves them alone; the EMA averages them).
        assert_eq!(
            paths,
            [
                "conv.weight",
                "conv.bias",
                "bn.gamma",
                "bn.beta",
                "bn.running_mean",
                "bn.running_var"
            ]
        );
        let groups: Vec<Group> = paths[..4].iter().map(|p| Group::of(p)).collect();
        assert_eq!(
            groups,
            [Group::Weight, Group::Bias, Group::NormWeight, Group::Bias]
        );
        assert!(
            is_frozen("model.3.cv1.conv.weight", 4)
                && !is_frozen("model.4.cv1.conv.weight", 4)
                && !is_frozen("model.10.x", 2)
        );
    }

    #[test]
    fn sgd_nesterov_steps_match_hand_computed_pytorch_values() {
        let device = Device::flex().autodiff();
        let mut model = tiny(&device);
        let mut opt = Optimizer::new(OptimizerKind::Sgd, 0.1, 0.937, 0, 10.0);
        let params = StepParams {
            bias_lr: 0.5,
            weight_lr: 0.1,
            momentum: 0.9,
        };
        // Step 1, weight: d = g + λp = 1 + 0.1·2 = 1.2; b = 1.2; d + μb = 1.2 + 1.08 = 2.28; p = 2
        // − 0.1·2.28 = 1.772. Bias (no decay, lr 0.5): d = 1, b = 1, step 1.9 → 0.5 − 0.95 = −0.45.
        let g = grads_of(&model, 1.0, &device);
        model = opt.step(model, g, params).0;
        assert!((value(&model.conv.weight) - 1.772).abs() < 1e-6);
        assert!((value(model.conv.bias.as_ref().unwrap()) + 0.45).abs() < 1e-6);
        // Step 2, weight: d = 1 + 0.1·1.772 = 1.1772; b = 0.9·1.2 + 1.1772 = 2.2572;
        // d + μb = 1.1772 + 2.03148 = 3.20868; p = 1.772 − 0.320868 = 1.451132.
        let g = grads_of(&model, 1.0, &device);
        model = opt.step(model, g, params).0;
        assert!(
            (value(&model.conv.weight) - 1.451132).abs() < 1e-5,
            "{}",
            value(&model.conv.weight)
        );
        // BatchNorm parameters got no gradient and are unchanged.
        assert_eq!(value(&model.bn.gamma), 1.0);
    }

    #[test]
    fn clipping_uses_the_global_norm() {
        let device = Device::flex().autodiff();
        let model = tiny(&device);
        // k = 30: dW = 30, db = 30 → global norm 42.43 > 10 → scale 10/42.43 = 0.23570; the
        // step (plain SGD, momentum 0, lr 1) moves W by 30·0.23570 = 7.0711.
        let mut opt = Optimizer::new(OptimizerKind::Sgd, 0.0, 0.0, 0, 10.0);
        let g = grads_of(&model, 30.0, &device);
        let (model, report) = opt.step(
            model,
            g,
            StepParams {
                bias_lr: 1.0,
                weight_lr: 1.0,
                momentum: 0.0,
            },
        );
        assert!(
            (report.grad_norm - 42.426407).abs() < 1e-3,
            "{}",
            report.grad_norm
        );
        assert!((value(&model.conv.weight) - (2.0 - 7.071068)).abs() < 1e-4);
    }

    #[test]
    fn adamw_first_step_moves_by_the_learning_rate() {
        let device = Device::flex().autodiff();
        let model = tiny(&device);
        let mut opt = Optimizer::new(OptimizerKind::AdamW, 0.01, 0.9, 0, 10.0);
        let g = grads_of(&model, 1.0, &device);
        // Step 1: p = 2·(1 − 0.1·0.01) = 1.998; m̂ = g, v̂ = g² → step ≈ lr·1 = 0.1 → 1.898.
        let (model, _) = opt.step(
            model,
            g,
            StepParams {
                bias_lr: 0.1,
                weight_lr: 0.1,
                momentum: 0.9,
            },
        );
        assert!(
            (value(&model.conv.weight) - 1.898).abs() < 1e-5,
            "{}",
            value(&model.conv.weight)
        );
    }

    #[test]
    fn freeze_matches_layer_prefixes_and_auto_picks_adamw_for_short_runs() {
        assert!(is_frozen("model.0.conv.weight", 1));
        // 1000 images, batch 16, 100 epochs: ceil(1000/64)·100 = 1600 ≤ 10 000 → AdamW,
        // lr = round(0.01 / 6, 6) = 0.001667 for nc = 2.
        let r = resolve(OptimizerChoice::Auto, 0.01, 0.937, 0.1, 2, 1000, 16, 100);
        assert_eq!(r.kind, OptimizerKind::AdamW);
        assert!((r.lr0 - 0.001667).abs() < 1e-12 && r.warmup_bias_lr == 0.0 && r.momentum == 0.9);
        let long = resolve(OptimizerChoice::Auto, 0.01, 0.937, 0.1, 2, 100_000, 16, 10);
        assert_eq!((long.kind, long.lr0), (OptimizerKind::Sgd, 0.01));
    }
}
