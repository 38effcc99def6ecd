//! CDR (de)serialisation of the [`crate::msgs`] structs, as rosbag2 stores and DDS carries them.
//!
//! A serialized ROS 2 message is a 4-byte encapsulation header followed by the CDR body:
//! `00 01 00 00` = CDR little-endian (what every ROS 2 RMW writes), `00 00 00 00` = CDR
//! big-endian. The last two bytes are options (ignored on read, written as zero). Alignment
//! inside the body is relative to the first byte after the header (`cdr-encoding` counts from
//! the start of the slice it is given). Parameter-list (PL_CDR) and XCDR2 encapsulations are not
//! used by ROS 2 topics and are rejected with [`CdrError::Encapsulation`].

use byteorder::{BigEndian, LittleEndian};
use serde::{Serialize, de::DeserializeOwned};

/// The encapsulation header rosbag2 and ROS 2 RMWs write: CDR little-endian, no options.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Errors decoding or encoding a serialized message.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    #[error("serialized message too short ({0} bytes; a CDR message has a 4-byte header)")]
    TooShort(usize),
    #[error(
        "unsupported CDR encapsulation {0:02x} {1:02x} (ROS 2 uses 00 01 = CDR_LE or 00 00 = CDR_BE)"
    )]
    Encapsulation(u8, u8),
    #[error("malformed CDR body: {0}")]
    Body(String),
}

/// Serializes `value` as a complete ROS 2 message (CDR_LE header + body).
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, CdrError> {
    let body = cdr_encoding::to_vec::<T, LittleEndian>(value)
        .map_err(|e| CdrError::Body(e.to_string()))?;
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decodes a complete ROS 2 message (header + body) into `T`.
///
/// Trailing bytes after the body are allowed (RMWs pad the message to a multiple of 4 bytes).
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CdrError> {
    if bytes.len() < 4 {
        return Err(CdrError::TooShort(bytes.len()));
    }
    let body = &bytes[4..];
    let r = match (bytes[0], bytes[1]) {
        (0x00, 0x01) => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        (0x00, 0x00) => cdr_encoding::from_bytes::<T, BigEndian>(body),
        (a, b) => return Err(CdrError::Encapsulation(a, b)),
    };
    r.map(|(v, _)| v).map_err(|e| CdrError::Body(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::*;

    #[test]
    fn image_layout_is_ros2_cdr() {
        let img = Image {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "cam".into(),
            },
            height: 1,
            width: 2,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 2,
            data: vec![7, 9],
        };
        let b = encode(&img).unwrap();
        let mut want = vec![0, 1, 0, 0];
        want.extend_from_slice(&1i32.to_le_bytes());
        want.extend_from_slice(&2u32.to_le_bytes());
        want.extend_from_slice(&4u32.to_le_bytes()); // "cam\0"
        want.extend_from_slice(b"cam\0");
        want.extend_from_slice(&1u32.to_le_bytes());
        want.extend_from_slice(&2u32.to_le_bytes());
        want.extend_from_slice(&6u32.to_le_bytes());
        want.extend_from_slice(b"mono8\0");
        want.push(0); // is_bigendian
        want.push(0); // pad to 4
        want.extend_from_slice(&2u32.to_le_bytes()); // step
        want.extend_from_slice(&2u32.to_le_bytes()); // data length
        want.extend_from_slice(&[7, 9]);
        assert_eq!(b, want);
        assert_eq!(decode::<Image>(&b).unwrap(), img);
    }

    #[test]
    fn camera_info_round_trip_with_f64_alignment() {
        let k = crate::camera::Intrinsics {
            width: 64,
            height: 48,
            fx: 50.0,
            fy: 51.0,
            cx: 31.5,
            cy: 23.5,
            distortion: crate::camera::Distortion::None,
        };
        let ci = CameraInfo::from_intrinsics(
            Header {
                stamp: Time { sec: 3, nanosec: 4 },
                frame_id: "c".into(),
            },
            &k,
        );
        let b = encode(&ci).unwrap();
        // header(8) + "c\0" string (4 + 2) → 14; u32 h, w → 22; "plumb_bob\0" at 24 (pad 2) …
        assert_eq!(decode::<CameraInfo>(&b).unwrap(), ci);
        let odom = Odometry {
            child_frame_id: "base_link".into(),
            ..Default::default()
        };
        assert_eq!(decode::<Odometry>(&encode(&odom).unwrap()).unwrap(), odom);
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        assert!(matches!(
            decode::<Image>(&[0, 1]),
            Err(CdrError::TooShort(2))
        ));
        assert!(matches!(
            decode::<Image>(&[0, 3, 0, 0, 1, 2, 3, 4]),
            Err(CdrError::Encapsulation(0, 3))
        ));
        let mut b = encode(&Image {
            data: vec![1; 100],
            ..Default::default()
        })
        .unwrap();
        b.truncate(b.len() - 10);
        assert!(matches!(decode::<Image>(&b), Err(CdrError::Body(_))));
        // absurd sequence length must not allocate or panic
        let mut c = vec![0, 1, 0, 0];
        c.extend_from_slice(&0u32.to_le_bytes());
        c.extend_from_slice(&0u32.to_le_bytes());
        c.extend_from_slice(&0xffff_fff0u32.to_le_bytes());
        assert!(decode::<Image>(&c).is_err());
    }

    #[test]
    fn big_endian_body_decodes() {
        let t = Float64 { data: 1.5 };
        let mut b = vec![0, 0, 0, 0];
        b.extend_from_slice(&cdr_encoding::to_vec::<_, BigEndian>(&t).unwrap());
        assert_eq!(decode::<Float64>(&b).unwrap(), t);
    }
}
