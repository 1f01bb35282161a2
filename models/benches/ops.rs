//! Operation-level A/B of [`gazegate_models::ops`] against what it replaces, on yolov9-t-sized
//! convolutions at batch 8 (Flex, the machine's threads): the convolution (Flex's vs
//! `conv_forward`), the input gradient (Flex's transposed convolution vs `input_grad`), the weight
//! gradient (Burn's generic fallback vs `weight_grad`), a whole Conv block forward + backward
//! (plain Burn vs the fused node), and the neck's `cat` and upsampling (Burn's vs ours). Each
//! pair runs alternately, medians of wall and process CPU time; one JSON report on stdout.
//!
//! ```sh
//! RAYON_NUM_THREADS=2 cargo bench -p gazegate-models --bench ops -- --repeats 15
//! ```

use std::time::Instant;

use burn::backend::Flex;
use burn::backend::flex::FlexTensor;
use burn::backend::ops::ModuleOps;
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::ops::ConvOptions;
use gazegate_models::ConvConfig;
use gazegate_models::bench::process_cpu_ms as cpu_ms;
use gazegate_models::ops::{
    self,
    conv_bn_act::{conv_forward, input_grad, weight_grad},
    kernels::ConvGeom,
};
use gazegate_report::bench::median;

/// Runs `a` and `b` alternately `repeats` times after one warm-up each; returns
/// (wall a, wall b, cpu a, cpu b) medians in ms.
fn ab(repeats: usize, mut a: impl FnMut(), mut b: impl FnMut()) -> [f64; 4] {
    a();
    b();
    let mut t = [vec![], vec![], vec![], vec![]];
    for _ in 0..repeats {
        for (i, f) in [&mut a as &mut dyn FnMut(), &mut b].into_iter().enumerate() {
            let (c0, w0) = (cpu_ms(), Instant::now());
            f();
            t[i].push(w0.elapsed().as_secs_f64() * 1e3);
            t[2 + i].push(cpu_ms() - c0);
        }
    }
    t.map(|v| median(&v))
}

/// One result of [`ab`] (wall a, wall b, CPU a, CPU b), printed to stderr and as a JSON row.
fn row(shape: &str, op: &str, r: [f64; 4]) -> serde_json::Value {
    eprintln!(
        "{shape:<22} {op:<14} old {:7.1} ms  new {:7.1} ms  ({:4.1}x)   CPU old {:6.0} new {:6.0} ({:4.1}x)",
        r[0],
        r[1],
        r[0] / r[1],
        r[2],
        r[3],
        r[2] / r[3]
    );
    serde_json::json!({"shape": shape, "op": op, "old_ms": r[0], "new_ms": r[1], "old_cpu_ms": r[2], "new_cpu_ms": r[3]})
}

fn random(shape: [usize; 4]) -> FlexTensor {
    Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &Device::flex())
        .try_into_primitive::<Flex>()
        .expect("flex tensor")
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let repeats = args
        .iter()
        .position(|a| a == "--repeats")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(9);
    let n = 8;
    // (c_in, c_out, k, s, h): the conv shapes that dominate yolov9-t at 320.
    let shapes = [
        (32, 32, 3, 1, 80),
        (64, 64, 3, 1, 40),
        (64, 96, 3, 2, 40),
        (128, 64, 1, 1, 40),
        (16, 32, 3, 2, 160),
    ];
    let mut rows = Vec::new();
    for (c_in, c_out, k, s, h) in shapes {
        let p = k / 2;
        let g = ConvGeom {
            c: c_in,
            h,
            w: h,
            k,
            s,
            p,
        };
        let (ho, wo) = g.out_hw();
        let x = random([n, c_in, h, h]);
        let w = random([c_out, c_in, k, k]);
        let dy = random([n, c_out, ho, wo]);
        let opt = ConvOptions::new([s, s], [p, p], [1, 1], 1);
        let fwd = ab(
            repeats,
            || drop(Flex::conv2d(x.clone(), w.clone(), None, opt.clone())),
            || drop(conv_forward(&x, &w, g, c_out)),
        );
        let dx = ab(
            repeats,
            || {
                drop(Flex::conv2d_x_backward(
                    x.clone(),
                    w.clone(),
                    dy.clone(),
                    opt.clone(),
                ))
            },
            || drop(input_grad(&w, &dy, g, n, c_out)),
        );
        let dw = ab(
            repeats,
            || {
                drop(Flex::conv2d_weight_backward(
                    x.clone(),
                    w.clone(),
                    dy.clone(),
                    opt.clone(),
                ))
            },
            || drop(weight_grad(&x, &dy, g, c_out)),
        );
        let device = Device::flex().autodiff();
        let block = ConvConfig::new(c_in, c_out)
            .with_k(k)
            .with_s(s)
            .init(&device);
        let xt = Tensor::<4>::random([n, c_in, h, h], Distribution::Normal(0.0, 1.0), &device)
            .require_grad();
        let step = |fused: bool| {
            ops::set_enabled(fused);
            let grads = block.forward(xt.clone()).sum().backward();
            drop(grads);
        };
        let blk = ab(repeats, || step(false), || step(true));
        let name = format!("{k}x{k} s{s} {c_in}->{c_out} @{h}");
        for (what, r) in [
            ("conv forward", fwd),
            ("input grad", dx),
            ("weight grad", dw),
            ("block fwd+bwd", blk),
        ] {
            rows.push(row(&name, what, r));
        }
    }
    rows.extend(copies(n, repeats));
    let threads = std::thread::available_parallelism().map_or(1, |v| v.get());
    println!(
        "{}",
        serde_json::to_string_pretty(
            &serde_json::json!({"batch": n, "repeats": repeats, "threads": threads, "rows": rows})
        )
        .expect("json")
    );
}

/// The neck's copies at 640 px sizes, forward + backward on `Autodiff<Flex>`, Burn's ops against
/// ours (`ops::set_enabled`): an ELAN-style `cat` of `chunk`'s two halves of a 64-channel map and
/// two 32-channel maps at 80², and the 2× upsampling of a 128-channel 20² map. As in the network,
/// the parts come out of (and their gradients go into) our SiLU nodes, and the output's gradient
/// is a dense tensor, so Burn's side pays for making its views contiguous where the model would.
fn copies(n: usize, repeats: usize) -> Vec<serde_json::Value> {
    let device = Device::flex().autodiff();
    let normal = |shape: [usize; 4]| {
        Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device).require_grad()
    };
    let act = |t: &Tensor<4>| ops::silu(t).expect("SiLU node on Autodiff<Flex>");
    let (x, c, d) = (
        normal([n, 64, 80, 80]),
        normal([n, 32, 80, 80]),
        normal([n, 32, 80, 80]),
    );
    let wts = Tensor::<4>::random([n, 128, 80, 80], Distribution::Default, &device);
    let cat = |fast: bool| {
        ops::set_enabled(fast);
        let halves = act(&x).chunk(2, 1);
        let parts = vec![halves[0].clone(), halves[1].clone(), act(&c), act(&d)];
        let y = if fast {
            ops::cat_channels(&parts).expect("fast path applies")
        } else {
            Tensor::cat(parts, 1)
        };
        drop((y * wts.clone()).sum().backward());
    };
    let up_in = normal([n, 128, 20, 20]);
    let up = |fast: bool| {
        ops::set_enabled(fast);
        drop(
            gazegate_models::upsample_nearest2(up_in.clone())
                .sum()
                .backward(),
        );
    };
    let mut rows = Vec::new();
    for (name, r) in [
        (
            "cat 4 parts -> 128 @80",
            ab(repeats, || cat(false), || cat(true)),
        ),
        ("upsample 128 @20", ab(repeats, || up(false), || up(true))),
    ] {
        rows.push(row(name, "fwd+bwd", r));
    }
    ops::set_enabled(true);
    rows
}
