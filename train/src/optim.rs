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
    Bias,
    /// BatchNorm scales: no decay.
    NormWeight,
    /// Convolution kernels: decay.
    Weight,
}

impl Group {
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

/// Optimizer state of one parameter, flattened.
#[derive(Debug, Clone)]
struct Slot {
    /// SGD momentum buffer or AdamW first moment.
    m: Tensor<1>,
    /// AdamW second moment.
    v: Option<Tensor<1>>,
}

/// The optimizer with its state (momentum buffers by parameter path).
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
    slots: BTreeMap<String, Slot>,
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
            slots: BTreeMap::new(),
        }
    }

    /// Apply one update to `module` from accumulated `grads`.
    pub fn step<M: Module>(
        &mut self,
        module: M,
        grads: Grads,
        params: StepParams,
    ) -> (M, StepReport) {
        let mut norm = NormVisitor {
            grads: &grads,
            path: Vec::new(),
            freeze: self.freeze,
            sum: None,
        };
        module.visit(&mut norm);
        let grad_norm = norm
            .sum
            .map(|s| s.into_scalar::<f32>().sqrt())
            .unwrap_or(0.0);
        let clip = (self.max_grad_norm / (grad_norm as f64 + 1e-6)).min(1.0);
        self.steps += 1;
        let mut mapper = UpdateMapper {
            optim: self,
            grads,
            path: Vec::new(),
            params,
            clip,
            updated: 0,
        };
        let module = module.map(&mut mapper);
        let updated = mapper.updated;
        (module, StepReport { grad_norm, updated })
    }

    /// The state as named host tensors (`<path>.m`, `<path>.v`) plus the step count.
    pub fn state(&self) -> Vec<(String, Vec<f32>)> {
        let host = |t: &Tensor<1>| {
            t.clone()
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("f32 state")
        };
        let mut out = Vec::new();
        for (path, slot) in &self.slots {
            out.push((format!("{path}.m"), host(&slot.m)));
            if let Some(v) = &slot.v {
                out.push((format!("{path}.v"), host(v)));
            }
        }
        out
    }

    /// Restore state written by [`Optimizer::state`].
    pub fn load_state(&mut self, steps: u64, tensors: Vec<(String, Vec<f32>)>, device: &Device) {
        self.steps = steps;
        self.slots.clear();
        let mut v_parts = Vec::new();
        for (name, values) in tensors {
            let t = Tensor::<1>::from_floats(values.as_slice(), device);
            if let Some(path) = name.strip_suffix(".m") {
                self.slots.insert(path.to_string(), Slot { m: t, v: None });
            } else if let Some(path) = name.strip_suffix(".v") {
                v_parts.push((path.to_string(), t));
            }
        }
        for (path, t) in v_parts {
            if let Some(slot) = self.slots.get_mut(&path) {
                slot.v = Some(t);
            }
        }
    }

    fn update(&mut self, path: &str, p: Tensor<1>, g: Tensor<1>, params: StepParams) -> Tensor<1> {
        let group = Group::of(path);
        let lr = match group {
            Group::Bias => params.bias_lr,
            _ => params.weight_lr,
        };
        let decay = if group == Group::Weight {
            self.weight_decay
        } else {
            0.0
        };
        match self.kind {
            OptimizerKind::Sgd => {
                let mu = params.momentum;
                let d = if decay > 0.0 {
                    g + p.clone() * decay
                } else {
                    g
                };
                let buf = match self.slots.remove(path) {
                    Some(slot) => slot.m * mu + d.clone(),
                    None => d.clone(),
                };
                let step = d + buf.clone() * mu;
                self.slots
                    .insert(path.to_string(), Slot { m: buf, v: None });
                p - step * lr
            }
            OptimizerKind::AdamW => {
                let (b1, b2, eps) = (self.beta1, 0.999f64, 1e-8f64);
                let p = if decay > 0.0 {
                    p.clone() * (1.0 - lr * decay)
                } else {
                    p
                };
                let (m, v) = match self.slots.remove(path) {
                    Some(Slot { m, v: Some(v) }) => (
                        m * b1 + g.clone() * (1.0 - b1),
                        v * b2 + g.square() * (1.0 - b2),
                    ),
                    _ => (g.clone() * (1.0 - b1), g.square() * (1.0 - b2)),
                };
                let t = self.steps as i32;
                let (bc1, bc2) = (1.0 - b1.powi(t), 1.0 - b2.powi(t));
                let denom = v.clone().sqrt() / bc2.sqrt() + eps;
                let out = p - m.clone() / denom * (lr / bc1);
                self.slots.insert(path.to_string(), Slot { m, v: Some(v) });
                out
            }
        }
    }
}

struct NormVisitor<'a> {
    grads: &'a Grads,
    path: Vec<String>,
    freeze: usize,
    sum: Option<Tensor<1>>,
}

impl ModuleVisitor for NormVisitor<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if is_frozen(&self.path.join("."), self.freeze) {
            return;
        }
        if let Some(g) = self.grads.map.get(&param.id) {
            let sq = g.clone().square().sum();
            self.sum = Some(match self.sum.take() {
                Some(s) => s + sq,
                None => sq,
            });
        }
    }
}

struct UpdateMapper<'a> {
    optim: &'a mut Optimizer,
    grads: Grads,
    path: Vec<String>,
    params: StepParams,
    clip: f64,
    updated: usize,
}

impl ModuleMapper for UpdateMapper<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let path = self.path.join(".");
        if is_frozen(&path, self.optim.freeze) {
            return param;
        }
        let (id, tensor, mapper) = param.consume();
        let Some(grad) = self.grads.map.remove(&id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let require_grad = tensor.is_require_grad();
        let dims = tensor.dims();
        let n: usize = dims.iter().product();
        let inner = if tensor.device().is_autodiff() {
            tensor.inner()
        } else {
            tensor
        };
        let g = grad;
        let g = if self.clip < 1.0 { g * self.clip } else { g };
        let updated = self
            .optim
            .update(&path, inner.reshape([n]), g, self.params)
            .reshape(dims);
        self.updated += 1;
        let mut out = Tensor::from_inner(updated);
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
