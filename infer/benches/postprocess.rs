//! Post-processing time per image on a synthetic head output shaped like a trained 2-class
//! yolov9-t's: a few objects, each covered by a cluster of confident, jittered anchors, and low
//! scores everywhere else. `cargo bench -p gazegate-infer --bench postprocess`.
//!
//! Prints min / median / max microseconds per image over repeats, for the predict thresholds
//! (conf 0.25) and the validation ones (conf 0.001, multi-label: thousands of candidates).

use std::time::Instant;

use gazegate_infer::{HeadShape, PostprocessConfig, Postprocessor};
use gazegate_report::bench::{Machine, Spread};

/// xorshift64*: deterministic and dependency-free; quality is irrelevant here.
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// `[4 + nc, A]` for a square input of `imgsz` with strides 8, 16, 32.
fn head(imgsz: usize, nc: usize, objects: usize, seed: u64) -> (Vec<f32>, HeadShape) {
    let anchors: usize = [8, 16, 32].iter().map(|s| (imgsz / s) * (imgsz / s)).sum();
    let mut rng = Rng(seed | 1);
    let mut data = vec![0f32; (4 + nc) * anchors];
    for a in 0..anchors {
        data[a] = rng.unit() * imgsz as f32;
        data[anchors + a] = rng.unit() * imgsz as f32;
        data[2 * anchors + a] = 8.0 + rng.unit() * 64.0;
        data[3 * anchors + a] = 8.0 + rng.unit() * 64.0;
        for c in 0..nc {
            // logits in [-9, -3]: scores 1e-4 .. 0.05, so conf 0.001 keeps most of them
            let logit = -9.0 + 6.0 * rng.unit();
            data[(4 + c) * anchors + a] = 1.0 / (1.0 + (-logit).exp());
        }
    }
    for o in 0..objects {
        let (cx, cy) = (rng.unit() * imgsz as f32, rng.unit() * imgsz as f32);
        let class = o % nc;
        for _ in 0..20 {
            let a = (rng.unit() * anchors as f32) as usize % anchors;
            data[a] = cx + rng.unit() * 4.0 - 2.0;
            data[anchors + a] = cy + rng.unit() * 4.0 - 2.0;
            data[2 * anchors + a] = 40.0 + rng.unit() * 4.0;
            data[3 * anchors + a] = 60.0 + rng.unit() * 4.0;
            data[(4 + class) * anchors + a] = 0.3 + 0.6 * rng.unit();
        }
    }
    (
        data,
        HeadShape {
            classes: nc,
            anchors,
        },
    )
}

fn main() {
    println!("machine: {}", Machine::detect());
    let repeats = 7;
    let calls = 200;
    for imgsz in [320usize, 640] {
        let (data, shape) = head(imgsz, 2, 10, imgsz as u64);
        for (name, config) in [
            ("predict", PostprocessConfig::default()),
            ("validation", PostprocessConfig::validation()),
        ] {
            let mut p = Postprocessor::new(config).expect("valid thresholds");
            let mut out = Vec::new();
            p.run_into(&data, shape, None, &mut out)
                .expect("shape matches");
            let kept = out.len();
            let samples: Vec<f64> = (0..repeats)
                .map(|_| {
                    let t = Instant::now();
                    for _ in 0..calls {
                        p.run_into(&data, shape, None, &mut out)
                            .expect("shape matches");
                    }
                    t.elapsed().as_secs_f64() * 1e6 / calls as f64
                })
                .collect();
            let s = Spread::of(&samples);
            println!(
                "postprocess/{name}/{imgsz} ({} anchors, {kept} kept): median {:.1} us/image (min {:.1}, max {:.1}, n = {})",
                shape.anchors, s.median, s.min, s.max, s.n
            );
        }
    }
}
