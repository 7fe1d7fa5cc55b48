//! visync's own messages (per-edge errors, metrics), protobuf-encoded like
//! the SDK's well-known ones. The Rust types are prost messages (the tests
//! decode them with the same types); the schema written to the recording is
//! their `FileDescriptorSet`, built here field by field.

use foxglove::{Encode, Schema};
use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

/// `/edges/<i>_<j>`: the true and the observer-side errors of the edge
/// "body i sees body j" at one recorded instant (design.md §6).
#[derive(Clone, PartialEq, Message)]
pub struct EdgeError {
    #[prost(uint32, tag = "1")]
    pub observer: u32,
    #[prost(uint32, tag = "2")]
    pub target: u32,
    #[prost(uint64, tag = "3")]
    pub step: u64,
    /// Angle of the relative rotation error (deg).
    #[prost(double, tag = "4")]
    pub rotation_error_deg: f64,
    /// `‖p_ij − d_ij‖` (m); absent for attitude laws.
    #[prost(double, optional, tag = "5")]
    pub position_error_m: Option<f64>,
    /// `‖e_e‖`, the reconstructed estimation error.
    #[prost(double, tag = "6")]
    pub e_e_norm: f64,
    /// `‖e_c‖`, the control error.
    #[prost(double, tag = "7")]
    pub e_c_norm: f64,
    /// A valid frame entered the step whose signals these are.
    #[prost(bool, tag = "8")]
    pub measured: bool,
}

/// `/metrics`: network-wide signals at one recorded instant.
#[derive(Clone, PartialEq, Message)]
pub struct Metrics {
    #[prost(uint64, tag = "1")]
    pub step: u64,
    /// `‖x(k)‖`, the stacked error of design.md §6.
    #[prost(double, tag = "2")]
    pub x_norm: f64,
}

const EDGE_FIELDS: &[(&str, Type)] = &[
    ("observer", Type::Uint32),
    ("target", Type::Uint32),
    ("step", Type::Uint64),
    ("rotation_error_deg", Type::Double),
    ("position_error_m", Type::Double),
    ("e_e_norm", Type::Double),
    ("e_c_norm", Type::Double),
    ("measured", Type::Bool),
];

const METRICS_FIELDS: &[(&str, Type)] = &[("step", Type::Uint64), ("x_norm", Type::Double)];

/// A one-message proto2 file `visync/<name>.proto` (proto2: every field
/// has presence, so an absent `position_error_m` reads as absent, not 0).
/// Field numbers are the 1-based positions, as in the structs above.
fn descriptor(name: &str, fields: &[(&str, Type)]) -> Vec<u8> {
    let field = fields
        .iter()
        .zip(1..)
        .map(|(&(n, t), number)| FieldDescriptorProto {
            name: Some(n.into()),
            number: Some(number),
            label: Some(Label::Optional as i32),
            r#type: Some(t as i32),
            json_name: Some(n.into()),
            ..Default::default()
        })
        .collect();
    FileDescriptorSet {
        file: vec![FileDescriptorProto {
            name: Some(format!("visync/{name}.proto")),
            package: Some("visync".into()),
            message_type: vec![DescriptorProto {
                name: Some(name.into()),
                field,
                ..Default::default()
            }],
            syntax: Some("proto2".into()),
            ..Default::default()
        }],
    }
    .encode_to_vec()
}

macro_rules! encode_as {
    ($ty:ty, $name:literal, $fields:expr) => {
        impl Encode for $ty {
            type Error = prost::EncodeError;
            fn get_schema() -> Option<Schema> {
                Some(Schema::new(
                    concat!("visync.", $name),
                    "protobuf",
                    descriptor($name, $fields),
                ))
            }
            fn get_message_encoding() -> String {
                "protobuf".into()
            }
            fn encode(&self, buf: &mut impl prost::bytes::BufMut) -> Result<(), Self::Error> {
                Message::encode(self, buf)
            }
            fn encoded_len(&self) -> Option<usize> {
                Some(Message::encoded_len(self))
            }
        }
    };
}

encode_as!(EdgeError, "EdgeError", EDGE_FIELDS);
encode_as!(Metrics, "Metrics", METRICS_FIELDS);

#[cfg(test)]
mod tests {
    use super::*;

    fn numbers(fields: &[(&str, Type)], name: &str) -> Vec<(String, i32)> {
        let set = FileDescriptorSet::decode(&descriptor(name, fields)[..]).unwrap();
        let m = &set.file[0].message_type[0];
        assert_eq!(m.name(), name);
        m.field
            .iter()
            .map(|f| (f.name().to_string(), f.number()))
            .collect()
    }

    /// The field number of a message with exactly one field set.
    fn tag_of(bytes: &[u8]) -> i32 {
        assert!(!bytes.is_empty());
        i32::from(bytes[0] >> 3)
    }

    /// The descriptor a reader decodes with numbers every field as prost
    /// encodes it (a mismatch would silently swap values in Foxglove).
    #[test]
    fn descriptors_number_the_fields_as_prost_encodes_them() {
        let zero = EdgeError::default();
        let one_field: Vec<(&str, EdgeError)> = vec![
            (
                "observer",
                EdgeError {
                    observer: 3,
                    ..zero.clone()
                },
            ),
            (
                "target",
                EdgeError {
                    target: 3,
                    ..zero.clone()
                },
            ),
            (
                "step",
                EdgeError {
                    step: 3,
                    ..zero.clone()
                },
            ),
            (
                "rotation_error_deg",
                EdgeError {
                    rotation_error_deg: 3.0,
                    ..zero.clone()
                },
            ),
            (
                "position_error_m",
                EdgeError {
                    position_error_m: Some(3.0),
                    ..zero.clone()
                },
            ),
            (
                "e_e_norm",
                EdgeError {
                    e_e_norm: 3.0,
                    ..zero.clone()
                },
            ),
            (
                "e_c_norm",
                EdgeError {
                    e_c_norm: 3.0,
                    ..zero.clone()
                },
            ),
            (
                "measured",
                EdgeError {
                    measured: true,
                    ..zero.clone()
                },
            ),
        ];
        let desc = numbers(EDGE_FIELDS, "EdgeError");
        assert_eq!(desc.len(), one_field.len());
        for ((name, msg), (dname, number)) in one_field.iter().zip(&desc) {
            assert_eq!(name, dname);
            assert_eq!(tag_of(&msg.encode_to_vec()), *number, "{name}");
        }
        let m = numbers(METRICS_FIELDS, "Metrics");
        let step = Metrics {
            step: 1,
            x_norm: 0.0,
        }
        .encode_to_vec();
        let x = Metrics {
            step: 0,
            x_norm: 1.0,
        }
        .encode_to_vec();
        assert_eq!(
            m,
            [
                ("step".to_string(), tag_of(&step)),
                ("x_norm".to_string(), tag_of(&x))
            ]
        );
    }
}
