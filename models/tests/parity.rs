//! Parity with the reference Ultralytics model on the shared fixture.
//!
//! Expected numbers: `tests/fixtures/yolov9t/reference_io.safetensors`, computed by Ultralytics
//! 8.4.190 (PyTorch, eval mode) from the same weights on its fixed 320×320 input (fixture
//! README). Tolerance: every compared tensor within 1e-4 of its maximum absolute value (float32
//! re-implementation; the bound), and, as the README suggests, decoded boxes within
//! 0.01 px and class scores within 1e-6 absolute.

mod common;

use burn::prelude::*;
use common::{assert_close, fixture, max_diff, values};
use gazegate_models::{CheckpointFormat, Error, YoloV9, YoloV9Config, read_checkpoint};

const REL: f32 = 1e-4;

fn reference(name: &str) -> (Vec<f32>, Vec<usize>) {
    let io =
        read_checkpoint(fixture("reference_io.safetensors")).expect("reference_io.safetensors");
    let data = &io.tensors[name];
    (
        data.try_to_vec::<f32>().expect("f32"),
        data.shape().to_vec(),
    )
}

/// Load `file`, run one forward at 320 and compare every output with the reference.
fn check_parity(file: &str, format: CheckpointFormat) {
    let device = Device::flex();
    let ckpt = read_checkpoint(fixture(file)).expect("fixture checkpoint");
    assert_eq!(ckpt.format, format);
    let mut model = YoloV9Config::ultralytics_t(80).init(&device);
    let report = model.load_checkpoint(&ckpt).expect("fixture loads");
    // 1,339 state-dict entries = 1,118 float tensors + 221 BatchNorm counters (keys.txt).
    assert!(report.is_exact(), "{report}");
    assert_eq!(report.applied.len(), 1118);
    assert_eq!(report.counters_ignored, 221);

    let (input, shape) = reference("input");
    assert_eq!(shape, [1, 3, 320, 320]);
    let x = Tensor::<1>::from_floats(input.as_slice(), &device).reshape([1, 3, 320, 320]);
    let out = model.valid().forward_all(x);

    for (name, t) in ["p3", "p4", "p5"].iter().zip(&out.neck) {
        let (expected, shape) = reference(name);
        assert_eq!(t.dims().to_vec(), shape, "{name} shape");
        assert_close(name, &values(t), &expected, REL);
    }
    let (box_ref, _) = reference("box_logits");
    assert_close(
        "box_logits",
        &values(&out.decoded.box_logits),
        &box_ref,
        REL,
    );
    let (cls_ref, _) = reference("cls_logits");
    assert_close(
        "cls_logits",
        &values(&out.decoded.cls_logits),
        &cls_ref,
        REL,
    );

    let (expected, shape) = reference("output");
    assert_eq!(out.decoded.output.dims().to_vec(), shape, "output shape");
    let actual = values(&out.decoded.output);
    assert_close("output", &actual, &expected, REL);
    let anchors = shape[2];
    let (boxes, scores) = (4 * anchors, expected.len());
    let (box_diff, _) = max_diff(&actual[..boxes], &expected[..boxes]);
    assert!(box_diff <= 0.01, "decoded boxes differ by {box_diff} px");
    let (score_diff, _) = max_diff(&actual[boxes..scores], &expected[boxes..scores]);
    assert!(score_diff <= 1e-6, "class scores differ by {score_diff}");
}

#[test]
fn safetensors_fixture_matches_the_ultralytics_outputs() {
    check_parity("yolov9t.safetensors", CheckpointFormat::Safetensors);
}

#[test]
fn ultralytics_pt_fixture_matches_the_ultralytics_outputs() {
    check_parity("yolov9t.pt", CheckpointFormat::Pytorch);
}

#[test]
fn a_wrong_input_shape_is_an_error_naming_the_expected_shape() {
    let err = YoloV9::check_input([1, 3, 300, 320]).unwrap_err();
    assert!(matches!(err, Error::InputShape { .. }));
    assert!(err.to_string().contains("[B, 3, H, W]"), "{err}");
    assert!(YoloV9::check_input([2, 1, 320, 320]).is_err());
    assert!(YoloV9::check_input([2, 3, 64, 96]).is_ok());
}
