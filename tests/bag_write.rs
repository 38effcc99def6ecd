//! Our MCAP rosbag2 writer: read back by our reader and by the independent Python `rosbags`.

mod bag_util;

use flow_docking::bag::decode::{CameraMessage, decode};
use flow_docking::bag::{Bag, Compression, QosProfile, RosbagWriter, WriteOptions, msgdefs};
use flow_docking::camera::Intrinsics;
use flow_docking::msgs::*;

fn image(i: u32, w: u32, h: u32) -> Image {
    let data: Vec<u8> = (0..w * h * 3)
        .map(|p| ((p * 7 + i * 13) % 251) as u8)
        .collect();
    Image {
        header: Header {
            stamp: Time {
                sec: 100 + i as i32,
                nanosec: 5_000_000 * i,
            },
            frame_id: "camera_optical".into(),
        },
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: w * 3,
        data,
    }
}

fn write_bag(
    dir: &std::path::Path,
    compression: Compression,
    reverse: bool,
) -> (Vec<Image>, CameraInfo) {
    let k = Intrinsics {
        width: 64,
        height: 48,
        fx: 60.0,
        fy: 61.0,
        cx: 31.5,
        cy: 23.5,
        distortion: flow_docking::camera::Distortion::None,
    };
    let mut w = RosbagWriter::create(
        dir,
        WriteOptions {
            compression,
            chunk_size: 16 * 1024,
        },
    )
    .unwrap();
    w.add_topic(
        "/camera/image_raw",
        msgdefs::IMAGE,
        &[QosProfile::sensor_data()],
    )
    .unwrap();
    w.add_topic("/camera/camera_info", msgdefs::CAMERA_INFO, &[])
        .unwrap();
    w.add_topic("/odom", msgdefs::ODOMETRY, &[]).unwrap();
    let imgs: Vec<Image> = (0..12).map(|i| image(i, 64, 48)).collect();
    let ci = CameraInfo::from_intrinsics(imgs[0].header.clone(), &k);
    let mut order: Vec<usize> = (0..imgs.len()).collect();
    if reverse {
        order.reverse();
    }
    for &i in &order {
        let t =
            (imgs[i].header.stamp.sec as i64) * 1_000_000_000 + imgs[i].header.stamp.nanosec as i64;
        w.write_msg("/camera/image_raw", t, &imgs[i]).unwrap();
        w.write_msg("/camera/camera_info", t + 1, &ci).unwrap();
        let od = Odometry {
            header: imgs[i].header.clone(),
            child_frame_id: "base_link".into(),
            twist: TwistWithCovariance {
                twist: Twist::forward(0.1 * i as f64),
                ..Default::default()
            },
            ..Default::default()
        };
        w.write_msg("/odom", t + 2, &od).unwrap();
    }
    let info = w.finish().unwrap();
    assert_eq!(info.message_count, 36);
    (imgs, ci)
}

fn check_own_reader(dir: &std::path::Path, imgs: &[Image], ci: &CameraInfo) {
    let bag = Bag::open(dir).unwrap();
    assert_eq!(bag.topics().len(), 3);
    assert_eq!(
        bag.topic("/camera/image_raw").unwrap().type_name,
        msgdefs::IMAGE
    );
    assert_eq!(bag.topic("/odom").unwrap().message_count, Some(12));
    let mut it = bag.messages(&[]).unwrap();
    let mut last = i64::MIN;
    let (mut ni, mut nc, mut no) = (0, 0, 0);
    for m in it.by_ref() {
        assert!(m.log_time >= last, "messages sorted by log time");
        last = m.log_time;
        match decode(&m).unwrap() {
            CameraMessage::Image(im) => {
                assert_eq!(im, imgs[ni]);
                ni += 1;
            }
            CameraMessage::Info(c) => {
                assert_eq!(&*c, ci);
                nc += 1;
            }
            CameraMessage::Odometry(o) => {
                assert!((o.twist.twist.linear.x - 0.1 * no as f64).abs() < 1e-12);
                no += 1;
            }
            CameraMessage::Compressed(_) => panic!("no compressed images written"),
        }
    }
    assert_eq!((ni, nc, no), (12, 12, 12));
    assert!(it.stats().clean());
    // topic filter
    let n = bag.messages(&["/odom".to_string()]).unwrap().count();
    assert_eq!(n, 12);
}

fn check_rosbags(dir: &std::path::Path, imgs: &[Image], ci: &CameraInfo) {
    let j = bag_util::rosbags_dump(dir);
    assert_eq!(
        j["topics"]["/camera/image_raw"]["type"],
        "sensor_msgs/msg/Image"
    );
    assert_eq!(j["topics"]["/camera/image_raw"]["count"], 12);
    let msgs = j["messages"].as_array().unwrap();
    assert_eq!(msgs.len(), 36);
    let ims: Vec<&serde_json::Value> = msgs
        .iter()
        .filter(|m| m["topic"] == "/camera/image_raw")
        .collect();
    for (m, im) in ims.iter().zip(imgs) {
        assert_eq!(m["stamp"][0], im.header.stamp.sec);
        assert_eq!(m["stamp"][1], im.header.stamp.nanosec);
        assert_eq!(m["frame_id"], "camera_optical");
        assert_eq!(m["width"], 64);
        assert_eq!(m["height"], 48);
        assert_eq!(m["encoding"], "rgb8");
        assert_eq!(m["step"], 192);
        assert_eq!(m["data_md5"], bag_util::md5_hex(&im.data));
    }
    let c = msgs
        .iter()
        .find(|m| m["topic"] == "/camera/camera_info")
        .unwrap();
    let k: Vec<f64> = c["k"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(k, ci.k.to_vec());
    assert_eq!(c["distortion_model"], "plumb_bob");
    let o: Vec<f64> = msgs
        .iter()
        .filter(|m| m["topic"] == "/odom")
        .map(|m| m["vx"].as_f64().unwrap())
        .collect();
    assert!((o[11] - 1.1).abs() < 1e-12);
}

#[test]
fn md5_helper_matches_rfc1321() {
    assert_eq!(bag_util::md5_hex(b""), "d41d8cd98f00b204e9800998ecf8427e");
    assert_eq!(
        bag_util::md5_hex(b"abc"),
        "900150983cd24fb0d6963f7d28e17f72"
    );
}

#[test]
fn uncompressed_round_trip_own_reader_and_rosbags() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("plain");
    let (imgs, ci) = write_bag(&dir, Compression::None, false);
    check_own_reader(&dir, &imgs, &ci);
    check_rosbags(&dir, &imgs, &ci);
}

#[test]
fn zstd_and_lz4_out_of_order_round_trip() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, c) in [("z", Compression::Zstd), ("l", Compression::Lz4)] {
        let dir = tmp.path().join(name);
        let (imgs, ci) = write_bag(&dir, c, true);
        check_own_reader(&dir, &imgs, &ci);
        if c == Compression::Zstd {
            // rosbags' MCAP reader supports zstd chunks (lz4 only with the optional lz4 module)
            check_rosbags(&dir, &imgs, &ci);
        }
    }
}

#[test]
fn metadata_yaml_has_rosbag2_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("meta");
    write_bag(&dir, Compression::None, false);
    let y: serde_yaml::Value =
        serde_yaml::from_str(&std::fs::read_to_string(dir.join("metadata.yaml")).unwrap()).unwrap();
    let i = &y["rosbag2_bagfile_information"];
    assert_eq!(i["version"].as_u64(), Some(8));
    assert_eq!(i["storage_identifier"].as_str(), Some("mcap"));
    assert_eq!(i["relative_file_paths"][0].as_str(), Some("meta_0.mcap"));
    assert_eq!(i["message_count"].as_u64(), Some(36));
    assert_eq!(
        i["starting_time"]["nanoseconds_since_epoch"].as_i64(),
        Some(100_000_000_000)
    );
    assert_eq!(i["duration"]["nanoseconds"].as_i64(), Some(11_055_000_002));
    let t = &i["topics_with_message_count"][0];
    assert_eq!(
        t["topic_metadata"]["name"].as_str(),
        Some("/camera/image_raw")
    );
    assert!(
        t["topic_metadata"]["type_description_hash"]
            .as_str()
            .unwrap()
            .starts_with("RIHS01_")
    );
    let q: serde_yaml::Value = serde_yaml::from_str(
        t["topic_metadata"]["offered_qos_profiles"]
            .as_str()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(q[0]["reliability"].as_u64(), Some(2));
    assert!(
        RosbagWriter::create(&dir, WriteOptions::default()).is_err(),
        "refuses a non-empty directory"
    );
}

#[test]
fn writer_rejects_bad_use() {
    let tmp = tempfile::tempdir().unwrap();
    let mut w = RosbagWriter::create(tmp.path().join("x"), WriteOptions::default()).unwrap();
    w.add_topic("/a", msgdefs::IMAGE, &[]).unwrap();
    w.add_topic("/a", msgdefs::IMAGE, &[]).unwrap();
    assert!(w.add_topic("/a", msgdefs::ODOMETRY, &[]).is_err());
    assert!(w.write("/b", 0, &[0, 1, 0, 0]).is_err());
    assert!(w.write("/a", -1, &[0, 1, 0, 0]).is_err());
    drop(w); // finishes: metadata.yaml exists even without finish()
    assert!(tmp.path().join("x/metadata.yaml").is_file());
    assert_eq!(
        Bag::open(tmp.path().join("x"))
            .unwrap()
            .messages(&[])
            .unwrap()
            .count(),
        0
    );
}

/// Our schema texts and RIHS01 hashes against the ones the independent `rosbags` typestore
/// generates for ROS 2 Jazzy.
#[test]
fn message_definitions_and_hashes_match_rosbags() {
    let types: Vec<String> = msgdefs::known_types()
        .into_iter()
        .filter(|t| !t.starts_with("flow_docking_msgs/"))
        .collect();
    let script = format!(
        "import json\nfrom rosbags.typesys import Stores, get_typestore\nts = get_typestore(Stores.ROS2_JAZZY)\nout = {{}}\nfor t in {types:?}:\n    out[t] = [ts.generate_msgdef(t, ros_version=2)[0], ts.hash_rihs01(t)]\nprint(json.dumps(out))\n"
    );
    let out = std::process::Command::new(bag_util::python())
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for t in &types {
        let ours = msgdefs::ros2msg_definition(t).unwrap();
        assert_eq!(
            ours.trim_end(),
            j[t][0].as_str().unwrap().trim_end(),
            "definition of {t}"
        );
        let h = msgdefs::type_hash(t);
        if !h.is_empty() {
            assert_eq!(h, j[t][1].as_str().unwrap(), "RIHS01 of {t}");
        }
    }
}
