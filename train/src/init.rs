//! Building a network whose fresh weights depend on a seed alone, for the trainer and the EMA.

use burn::prelude::*;
use gazegate_models::{YoloV9, YoloV9Config};

/// Serialises network construction in this process: Burn's weight initialisation draws from the
/// device's global generator, so a seeded initialisation is only repeatable while no other
/// thread initialises a network at the same time (parallel tests, several trainers).
static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Build a network; with a seed, its fresh weights are a function of the seed alone.
pub(crate) fn init_model(config: &YoloV9Config, device: &Device, seed: Option<u64>) -> YoloV9 {
    let _guard = INIT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(seed) = seed {
        device.seed(seed);
    }
    let model = config.init(device);
    // Parameters initialise lazily on first use: force it now, while the lock is held.
    struct Touch;
    impl burn::module::ModuleVisitor for Touch {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            let _ = param.val();
        }
    }
    model.visit(&mut Touch);
    model
}
