//! Checkpoint import, class-count changes, native save/load and bad files.

mod common;

use std::io::Write;

use burn::prelude::*;
use common::{fixture, values};
use gazegate_models::{
    Error, HeadFlavour, Variant, YoloV9, YoloV9Config, read_checkpoint, state_dict_shapes,
};

fn tensor_values(model: &YoloV9, key: &str) -> Vec<f32> {
    use burn::store::{BurnToPyTorchAdapter, ModuleSnapshot};
    let t = model
        .collect(None, Some(Box::new(BurnToPyTorchAdapter)), true)
        .into_iter()
        .find(|t| t.name == key)
        .unwrap_or_else(|| panic!("{key} in model"));
    burn::store::bridge::to_data(&t)
        .expect("data")
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32")
}

fn write_bytes(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let path = dir.path().join(name);
    std::fs::File::create(&path)
        .and_then(|mut f| f.write_all(bytes))
        .expect("temp file");
    path
}

#[test]
fn every_fixture_key_and_shape_maps_onto_the_network() {
    let ckpt = read_checkpoint(fixture("yolov9t.safetensors")).expect("fixture");
    let model = YoloV9Config::ultralytics_t(80).init(&Device::flex());
    let ours = state_dict_shapes(&model);
    // keys.txt: 1,339 entries, of which 221 are num_batches_tracked.
    assert_eq!(ours.len(), 1118);
    for (key, shape) in &ours {
        assert_eq!(ckpt.shape(key).as_ref(), Some(shape), "{key}");
    }
    assert_eq!(ckpt.tensors.len(), ours.len());
    assert_eq!(ckpt.infer_config(), Some(YoloV9Config::ultralytics_t(80)));
}

#[test]
fn a_checkpoint_of_another_variant_is_an_error_listing_the_shapes() {
    let ckpt = read_checkpoint(fixture("yolov9t.safetensors")).expect("fixture");
    let mut model = YoloV9Config::new(Variant::S).init(&Device::flex());
    let err = model.load_checkpoint(&ckpt).unwrap_err();
    let Error::CheckpointMismatch { report, .. } = &err else {
        panic!("{err}")
    };
    assert!(
        report
            .shape_mismatches
            .iter()
            .any(|m| m.key == "model.0.conv.weight"
                && m.expected == [32, 3, 3, 3]
                && m.found == [16, 3, 3, 3])
    );
    let msg = err.to_string();
    assert!(
        msg.contains("model.0.conv.weight expected [32, 3, 3, 3] found [16, 3, 3, 3]"),
        "{msg}"
    );
    assert!(
        msg.contains("looks like yolov9t (nc=80, Ultralytics Detect head)"),
        "{msg}"
    );
}

#[test]
fn an_ultralytics_checkpoint_does_not_load_into_the_official_head() {
    let ckpt = read_checkpoint(fixture("yolov9t.safetensors")).expect("fixture");
    let mut model = YoloV9Config::gelan_t(80).init(&Device::flex());
    let err = model.load_checkpoint(&ckpt).unwrap_err();
    let Error::CheckpointMismatch { report, .. } = &err else {
        panic!("{err}")
    };
    assert!(!report.shape_mismatches.is_empty());
    assert!(
        report
            .shape_mismatches
            .iter()
            .all(|m| m.key.starts_with("model.22.")),
        "{report}"
    );
    assert!(report.missing.is_empty() && report.unused.is_empty());
}

#[test]
fn a_different_class_count_loads_all_but_the_class_branch_with_the_bias_prior() {
    let ckpt = read_checkpoint(fixture("yolov9t.safetensors")).expect("fixture");
    let mut model = YoloV9Config::ultralytics_t(3).init(&Device::flex());
    let report = model.load_checkpoint(&ckpt).expect("partial load");
    // Ultralytics' class tower width is max(64, min(nc, 100)): 80 in the checkpoint, 64 here, so
    // every cv3 tensor changes shape: 3 levels × (2 Conv × 5 tensors + weight + bias) = 36.
    assert_eq!(report.reinitialized.len(), 36, "{report}");
    assert!(
        report
            .reinitialized
            .iter()
            .all(|k| k.starts_with("model.22.cv3."))
    );
    assert_eq!(report.applied.len(), 1118 - 36);
    assert_eq!(report.checkpoint_nc, Some(80));
    assert_eq!(
        tensor_values(&model, "model.0.conv.weight"),
        ckpt.tensors["model.0.conv.weight"]
            .try_to_vec::<f32>()
            .unwrap()
    );
    assert_eq!(
        tensor_values(&model, "model.22.cv2.1.2.bias"),
        ckpt.tensors["model.22.cv2.1.2.bias"]
            .try_to_vec::<f32>()
            .unwrap()
    );
    // bias_init: ln(5 / nc / (640 / s)²) for s = 8, 16, 32.
    for (level, s) in [8.0f64, 16.0, 32.0].iter().enumerate() {
        let prior = (5.0 / 3.0 / (640.0 / s).powi(2)).ln() as f32;
        let bias = tensor_values(&model, &format!("model.22.cv3.{level}.2.bias"));
        assert_eq!(bias.len(), 3);
        assert!(
            bias.iter().all(|b| (b - prior).abs() < 1e-6),
            "{bias:?} vs {prior}"
        );
    }
}

#[test]
fn the_official_head_keeps_its_class_tower_when_only_the_output_changes() {
    // DDetect's class tower is max(64, min(2·nc, 128)) = 128 for nc = 80 and for nc = 64, so only
    // the 1×1 outputs (weight + bias per level) are re-initialised.
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gelan-t.safetensors");
    YoloV9Config::gelan_t(80)
        .init(&device)
        .save(&path)
        .expect("save");
    let ckpt = read_checkpoint(&path).expect("read back");
    let mut model = YoloV9Config::gelan_t(64).init(&device);
    let report = model.load_checkpoint(&ckpt).expect("partial load");
    assert_eq!(report.reinitialized.len(), 6, "{report}");
    assert!(report.reinitialized.iter().all(|k| k.contains(".2.")));
    assert_eq!(model.config().head, HeadFlavour::DDetect);
}

#[test]
fn native_save_and_load_round_trip_names_values_and_config() {
    let device = Device::flex();
    let ckpt = read_checkpoint(fixture("yolov9t.pt")).expect("fixture");
    let mut model = YoloV9Config::ultralytics_t(80).init(&device);
    model.load_checkpoint(&ckpt).expect("load");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("native.safetensors");
    model.save(&path).expect("save");

    let saved = read_checkpoint(&path).expect("read native");
    assert_eq!(saved.config, Some(YoloV9Config::ultralytics_t(80)));
    let names: Vec<&String> = saved.tensors.keys().collect();
    let expected: Vec<&String> = ckpt.tensors.keys().collect();
    assert_eq!(
        names, expected,
        "native names are the Ultralytics state-dict names"
    );
    for (key, data) in &ckpt.tensors {
        assert_eq!(
            saved.tensors[key].try_to_vec::<f32>().unwrap(),
            data.try_to_vec::<f32>().unwrap(),
            "{key}"
        );
    }
    let (again, report) = YoloV9::load(&path, &device).expect("load native");
    assert!(report.is_exact());
    assert_eq!(again.config(), model.config());
    assert_eq!(
        values(&again.head().dfl.conv.weight.val()),
        (0..16).map(|k| k as f32).collect::<Vec<_>>()
    );
}

/// The fixture `.pt` holds f16 values (Ultralytics saves half precision), so a half-precision
/// native save must give back exactly those values, in half the bytes of an f32 save.
#[test]
fn a_half_precision_save_keeps_f16_values_exactly_in_half_the_bytes() {
    use gazegate_models::export::Precision;
    let device = Device::flex();
    let ckpt = read_checkpoint(fixture("yolov9t.pt")).expect("fixture");
    let mut model = YoloV9Config::ultralytics_t(80).init(&device);
    model.load_checkpoint(&ckpt).expect("load");
    let dir = tempfile::tempdir().unwrap();
    let (full, half) = (
        dir.path().join("f32.safetensors"),
        dir.path().join("f16.safetensors"),
    );
    model.save(&full).expect("save f32");
    model.save_as(&half, Precision::F16).expect("save f16");

    let bytes = std::fs::read(&half).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).expect("valid safetensors");
    assert!(
        file.tensors()
            .iter()
            .all(|(_, v)| v.dtype() == safetensors::Dtype::F16),
        "every tensor stored as f16"
    );
    let full_bytes = std::fs::read(&full).unwrap();
    let data_len = |f: &safetensors::SafeTensors| {
        f.tensors()
            .iter()
            .map(|(_, v)| v.data().len())
            .sum::<usize>()
    };
    let f32_data = data_len(&safetensors::SafeTensors::deserialize(&full_bytes).unwrap());
    assert_eq!(data_len(&file) * 2, f32_data, "tensor data halves");

    let saved = read_checkpoint(&half).expect("read half");
    assert_eq!(saved.config, Some(YoloV9Config::ultralytics_t(80)));
    for (key, data) in &ckpt.tensors {
        assert_eq!(
            saved.tensors[key]
                .clone()
                .convert::<f32>()
                .try_to_vec::<f32>()
                .unwrap(),
            data.try_to_vec::<f32>().unwrap(),
            "{key}"
        );
    }
    let (_, report) = YoloV9::load(&half, &device).expect("load half");
    assert!(report.is_exact());
}

#[test]
fn truncated_checkpoints_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["yolov9t.pt", "yolov9t.safetensors"] {
        let bytes = std::fs::read(fixture(name)).unwrap();
        for cut in [bytes.len() / 2, 200] {
            let path = write_bytes(&dir, &format!("cut-{cut}-{name}"), &bytes[..cut]);
            let err = read_checkpoint(&path).unwrap_err();
            assert!(
                matches!(err, Error::Unreadable { .. } | Error::NotACheckpoint { .. }),
                "{name} cut at {cut}: {err}"
            );
            assert!(
                err.to_string().contains(&path.display().to_string()),
                "{err}"
            );
        }
    }
}

#[test]
fn files_that_are_not_checkpoints_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let text = write_bytes(&dir, "notes.txt", b"class cx cy w h\n0 0.5 0.5 0.1 0.1\n");
    let err = read_checkpoint(&text).unwrap_err();
    assert!(matches!(err, Error::NotACheckpoint { .. }), "{err}");
    let empty = write_bytes(&dir, "empty.pt", b"");
    let err = read_checkpoint(&empty).unwrap_err();
    assert!(err.to_string().contains("empty"), "{err}");
    let err = read_checkpoint(dir.path().join("absent.pt")).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err}");
    // Valid safetensors, but not a YOLOv9: reference_io holds only activations.
    let io = read_checkpoint(fixture("reference_io.safetensors")).expect("readable");
    let err = YoloV9::from_checkpoint(&io, None, &Device::flex()).unwrap_err();
    assert!(
        err.to_string().contains("do not describe a YOLOv9"),
        "{err}"
    );
    let err = YoloV9::from_checkpoint(&io, Some(YoloV9Config::ultralytics_t(80)), &Device::flex())
        .unwrap_err();
    let Error::CheckpointMismatch { report, .. } = &err else {
        panic!("{err}")
    };
    assert_eq!(report.missing.len(), 1118);
    assert!(report.unused.contains(&"input".to_string()));
}
