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
/// `From` both ways between the JSON and proto gate parameters: the same fields, the frame
/// policy an enum on one side and its number on the other.
macro_rules! mirror_params {
    ([$($field:ident),+ $(,)?]) => {
        impl From<json::GateParams> for v1::GateParams {
            fn from(v: json::GateParams) -> Self {
                Self {
                    $($field: v.$field,)+
                    frame_policy: v.frame_policy.map(|p| policy_proto(p) as i32),
                }
            }
        }
        impl From<v1::GateParams> for json::GateParams {
            fn from(v: v1::GateParams) -> Self {
                Self {
                    $($field: v.$field,)+
                    frame_policy: v.frame_policy.and_then(policy_json),
                }
            }
        }
    };
}

mirror_params!([
    n_on,
    n_off,
    rho_on,
    rho_off,
    margin_px,
    sync_tolerance_ms,
    min_confidence
]);

fn policy_proto(p: json::FramePolicy) -> v1::FramePolicy {
    match p {
        json::FramePolicy::Latest => v1::FramePolicy::Latest,
        json::FramePolicy::EveryFrame => v1::FramePolicy::EveryFrame,
    }
}

/// An unknown or unspecified number is no policy (the server's default).
fn policy_json(number: i32) -> Option<json::FramePolicy> {
    match v1::FramePolicy::try_from(number).ok()? {
        v1::FramePolicy::Latest => Some(json::FramePolicy::Latest),
        v1::FramePolicy::EveryFrame => Some(json::FramePolicy::EveryFrame),
        v1::FramePolicy::Unspecified => None,
    }
}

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
            frame_policy: Some(json::FramePolicy::EveryFrame),
            ..Default::default()
        };
        let proto = v1::GateParams::from(p.clone());
        assert_eq!(
            (proto.n_on, proto.n_off, proto.rho_off),
            (Some(3), None, Some(0.5))
        );
        assert_eq!(proto.frame_policy(), v1::FramePolicy::EveryFrame);
        assert_eq!(json::GateParams::from(proto), p);
        for unset in [None, Some(0), Some(99)] {
            let proto = v1::GateParams {
                frame_policy: unset,
                ..Default::default()
            };
            assert_eq!(
                json::GateParams::from(proto).frame_policy,
                None,
                "{unset:?}"
            );
        }
    }
}
