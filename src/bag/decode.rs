//! Typed decoding of the camera-side messages of a bag into the [`crate::msgs`] structs.

use crate::msgs::{CameraInfo, CompressedImage, Image, Odometry};

use super::{BagMessage, CdrError, msgdefs};

/// A decoded message of one of the types replay and play use.
#[derive(Clone, Debug, PartialEq)]
pub enum CameraMessage {
    Image(Image),
    Compressed(CompressedImage),
    Info(Box<CameraInfo>),
    Odometry(Box<Odometry>),
}

/// Why a message could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    #[error("topic {topic}: serialization format {format:?} is not CDR")]
    Format { topic: String, format: String },
    #[error("topic {topic}: type {type_name} is not one replay decodes")]
    Type { topic: String, type_name: String },
    #[error("topic {topic} at {log_time} ns: {source}")]
    Cdr {
        topic: String,
        log_time: i64,
        source: CdrError,
    },
}

/// Decodes `msg` by its recorded type.
pub fn decode(msg: &BagMessage) -> Result<CameraMessage, DecodeError> {
    if !msg.serialization_format.is_empty() && &*msg.serialization_format != "cdr" {
        return Err(DecodeError::Format {
            topic: msg.topic.to_string(),
            format: msg.serialization_format.to_string(),
        });
    }
    let err = |source| DecodeError::Cdr {
        topic: msg.topic.to_string(),
        log_time: msg.log_time,
        source,
    };
    let d = &msg.data;
    Ok(match &*msg.type_name {
        msgdefs::IMAGE => CameraMessage::Image(super::cdr::decode(d).map_err(err)?),
        msgdefs::COMPRESSED_IMAGE => CameraMessage::Compressed(super::cdr::decode(d).map_err(err)?),
        msgdefs::CAMERA_INFO => CameraMessage::Info(Box::new(super::cdr::decode(d).map_err(err)?)),
        msgdefs::ODOMETRY => CameraMessage::Odometry(Box::new(super::cdr::decode(d).map_err(err)?)),
        other => {
            return Err(DecodeError::Type {
                topic: msg.topic.to_string(),
                type_name: other.to_string(),
            });
        }
    })
}
