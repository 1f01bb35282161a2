//! Parameter counts of the built networks against the reference implementations.
//!
//! Expected numbers: the Ultralytics yaml headers (`cfg/models/v9/yolov9{t,s,m,c}.yaml`,
//! 8.4.190: "2128720 parameters", "7318368", "20216160", "25590912"; trainable form, i.e.
//! `sum(p.numel() for p in model.parameters())`, DFL weights included, BatchNorm running
//! statistics excluded) and, for the official gelan-t with its DDetect head, 2,442,640 from
//! `shared/design/yolov9.md` §1.2 (its fused count 2,407,632 reproduces WongKinYiu/yolov9#505).
//! Exact equality: a count is an integer.

use burn::prelude::*;
use gazegate_models::{HeadFlavour, Variant, YoloV9Config};

macro_rules! param_count {
    ($($name:ident: $config:expr => $expected:expr;)*) => {$(
        #[test]
        fn $name() {
            let model = $config.init(&Device::flex());
            assert_eq!(model.param_count(), $expected);
        }
    )*};
}

param_count! {
    ultralytics_yolov9t_has_2_128_720_parameters: YoloV9Config::ultralytics_t(80) => 2_128_720;
    official_gelan_t_has_2_442_640_parameters: YoloV9Config::gelan_t(80) => 2_442_640;
    ultralytics_yolov9s_has_7_318_368_parameters: YoloV9Config::new(Variant::S) => 7_318_368;
    ultralytics_yolov9m_has_20_216_160_parameters: YoloV9Config::new(Variant::M) => 20_216_160;
    ultralytics_yolov9c_has_25_590_912_parameters: YoloV9Config::new(Variant::C) => 25_590_912;
}

#[test]
fn fusing_gelan_t_leaves_2_407_632_parameters() {
    // yolov9.md §1.2: fused gelan-t = 2,407,632 (WongKinYiu/yolov9#505).
    let model = YoloV9Config::new(Variant::T)
        .with_head(HeadFlavour::DDetect)
        .init(&Device::flex());
    assert_eq!(model.fuse().param_count(), 2_407_632);
}
