//! Conversions between the JSON and protobuf forms of the messages that have the same fields
//! in both (the JSON types are written to match the `.proto`), so the server converts a domain
//! value to one wire form only and derives the other from it.

use crate::{json, v1};

/// `From` both ways between two structs with the same field names and types, field by field.
macro_rules! mirror {
    ($a:ty, $b:ty, [$($field:ident),+ $(,)?]) => {
        impl From<$a> for $b {
            fn from(v: $a) -> Self {
                Self { $($field: v.$field),+ }
            }
        }
        impl From<$b> for $a {
            fn from(v: $b) -> Self {
                Self { $($field: v.$field),+ }
            }
        }
    };
}

mirror!(
    json::Detection,
    v1::Detection,
    [x1, y1, x2, y2, confidence, class_id, class_name]
);
mirror!(
    json::GateParams,
    v1::GateParams,
    [
        n_on,
        n_off,
        rho_on,
        rho_off,
        margin_px,
        sync_tolerance_ms,
        min_confidence
    ]
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_detection_and_gate_params_survive_the_round_trip() {
        let d = json::Detection {
            x1: 1.0,
            y1: 2.0,
            x2: 3.0,
            y2: 4.0,
            confidence: 0.5,
            class_id: 1,
            class_name: "box-not-grasped".into(),
        };
        assert_eq!(json::Detection::from(v1::Detection::from(d.clone())), d);
        let p = json::GateParams {
            n_on: Some(3),
            rho_off: Some(0.5),
            ..Default::default()
        };
        let proto = v1::GateParams::from(p.clone());
        assert_eq!(
            (proto.n_on, proto.n_off, proto.rho_off),
            (Some(3), None, Some(0.5))
        );
        assert_eq!(json::GateParams::from(proto), p);
    }
}
