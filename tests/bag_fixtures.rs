//! Reading bags written by an independent tool (the Python `rosbags` library, see
//! tests/fixtures/make_fixtures.py): every decoded field against the writer's own record
//! (tests/fixtures/bags/expected.json) and against the documented pixel formulas.

mod bag_util;

use flow_docking::bag::decode::{CameraMessage, decode};
use flow_docking::bag::{Bag, Storage};
use serde_json::Value;

const W: usize = 64;
const H: usize = 48;

fn expected() -> Value {
    let t = std::fs::read_to_string(bag_util::fixtures().join("bags/expected.json")).unwrap();
    serde_json::from_str(&t).unwrap()
}

fn rgb8(i: usize, step: usize) -> Vec<u8> {
    let mut b = vec![0xEE; H * step];
    for y in 0..H {
        for x in 0..W {
            for c in 0..3 {
                b[y * step + 3 * x + c] = ((3 * x + 5 * y + 7 * i + 40 * c) % 256) as u8;
            }
        }
    }
    b
}

fn mono8(i: usize, step: usize) -> Vec<u8> {
    let mut b = vec![0xEE; H * step];
    for y in 0..H {
        for x in 0..W {
            b[y * step + x] = ((4 * x + 3 * y + 11 * i) % 256) as u8;
        }
    }
    b
}

fn stamp(v: &Value) -> (i64, u64) {
    (v["stamp"][0].as_i64().unwrap(), v["stamp"][1].as_u64().unwrap())
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

/// Reads bag `name` and checks every message against expected.json; returns the images.
fn check(name: &str, storage: Storage) -> Vec<CameraMessage> {
    let exp = expected();
    let exp = exp[name].as_array().unwrap();
    let bag = Bag::open(bag_util::fixtures().join("bags").join(name)).unwrap();
    assert_eq!(bag.files.len(), 1);
    assert_eq!(bag.files[0].1, storage);
    let mut msgs = bag.messages(&[]).unwrap();
    let got: Vec<_> = msgs.by_ref().collect();
    assert!(msgs.stats().clean(), "{:?}", msgs.stats());
    assert_eq!(got.len(), exp.len(), "{name}: message count");
    let mut images = Vec::new();
    for (m, e) in got.iter().zip(exp) {
        assert_eq!(&*m.topic, e["topic"].as_str().unwrap());
        assert_eq!(&*m.type_name, e["type"].as_str().unwrap());
        assert_eq!(m.log_time, e["log_time"].as_i64().unwrap(), "{name}: log-time order");
        let d = decode(m).unwrap();
        match &d {
            CameraMessage::Image(im) => {
                assert_eq!((im.header.stamp.sec as i64, im.header.stamp.nanosec as u64), stamp(e));
                assert_eq!(im.header.frame_id, e["frame_id"].as_str().unwrap());
                assert_eq!(im.height as u64, e["height"].as_u64().unwrap());
                assert_eq!(im.width as u64, e["width"].as_u64().unwrap());
                assert_eq!(im.encoding, e["encoding"].as_str().unwrap());
                assert_eq!(im.is_bigendian as u64, e["is_bigendian"].as_u64().unwrap());
                assert_eq!(im.step as u64, e["step"].as_u64().unwrap());
                assert_eq!(im.data.len() as u64, e["data_len"].as_u64().unwrap());
                assert_eq!(bag_util::md5_hex(&im.data), e["data_md5"].as_str().unwrap());
                images.push(d.clone());
            }
            CameraMessage::Compressed(c) => {
                assert_eq!((c.header.stamp.sec as i64, c.header.stamp.nanosec as u64), stamp(e));
                assert_eq!(c.header.frame_id, e["frame_id"].as_str().unwrap());
                assert_eq!(c.format, e["format"].as_str().unwrap());
                assert_eq!(c.data.len() as u64, e["data_len"].as_u64().unwrap());
                assert_eq!(bag_util::md5_hex(&c.data), e["data_md5"].as_str().unwrap());
                images.push(d.clone());
            }
            CameraMessage::Info(ci) => {
                assert_eq!((ci.header.stamp.sec as i64, ci.header.stamp.nanosec as u64), stamp(e));
                assert_eq!(ci.header.frame_id, e["frame_id"].as_str().unwrap());
                assert_eq!(ci.height as u64, e["height"].as_u64().unwrap());
                assert_eq!(ci.width as u64, e["width"].as_u64().unwrap());
                assert_eq!(ci.distortion_model, e["distortion_model"].as_str().unwrap());
                assert_eq!(ci.d, f64s(&e["d"]));
                assert_eq!(ci.k.to_vec(), f64s(&e["k"]));
                assert_eq!(ci.r.to_vec(), f64s(&e["r"]));
                assert_eq!(ci.p.to_vec(), f64s(&e["p"]));
                assert_eq!(ci.binning_x as u64, e["binning_x"].as_u64().unwrap());
                assert_eq!(ci.binning_y as u64, e["binning_y"].as_u64().unwrap());
                let k = ci.intrinsics().unwrap();
                assert_eq!((k.width, k.height, k.fx, k.fy, k.cx, k.cy), (64, 48, 58.5, 59.25, 31.75, 23.5));
            }
            CameraMessage::Odometry(o) => {
                assert_eq!((o.header.stamp.sec as i64, o.header.stamp.nanosec as u64), stamp(e));
                assert_eq!(o.header.frame_id, e["frame_id"].as_str().unwrap());
                assert_eq!(o.child_frame_id, e["child_frame_id"].as_str().unwrap());
                assert_eq!(o.pose.pose.position.x, e["x"].as_f64().unwrap());
                assert_eq!(o.pose.pose.orientation.w, e["qw"].as_f64().unwrap());
                assert_eq!(o.twist.twist.linear.x, e["vx"].as_f64().unwrap());
                assert_eq!(o.twist.twist.angular.z, e["wz"].as_f64().unwrap());
            }
        }
    }
    images
}

fn image_data(m: &CameraMessage) -> (&str, u32, &[u8]) {
    match m {
        CameraMessage::Image(i) => (&i.encoding, i.step, &i.data),
        _ => panic!("raw image expected"),
    }
}

#[test]
fn mcap_rgb8_out_of_order_written() {
    let imgs = check("mcap_rgb8", Storage::Mcap);
    assert_eq!(imgs.len(), 4);
    for (i, m) in imgs.iter().enumerate() {
        let (enc, step, data) = image_data(m);
        assert_eq!((enc, step), ("rgb8", 192));
        assert_eq!(data, &rgb8(i, 192)[..], "frame {i} pixels");
    }
}

#[test]
fn mcap_zstd_chunks_mono8_padded_rows() {
    // the fixture really is zstd-chunked
    let bytes = std::fs::read(bag_util::fixtures().join("bags/mcap_zstd_mono8/mcap_zstd_mono8.mcap")).unwrap();
    assert!(bytes.windows(4).any(|w| w == b"zstd"));
    let imgs = check("mcap_zstd_mono8", Storage::Mcap);
    assert_eq!(imgs.len(), 5);
    for (i, m) in imgs.iter().enumerate() {
        let (enc, step, data) = image_data(m);
        assert_eq!((enc, step), ("mono8", 72));
        assert_eq!(data, &mono8(i, 72)[..]);
    }
}

#[test]
fn sqlite_rgb8_padded_rows() {
    let imgs = check("sqlite_rgb8", Storage::Sqlite3);
    assert_eq!(imgs.len(), 3);
    for (i, m) in imgs.iter().enumerate() {
        let (enc, step, data) = image_data(m);
        assert_eq!((enc, step), ("rgb8", 196));
        assert_eq!(data, &rgb8(i, 196)[..]);
    }
}

#[test]
fn sqlite_compressed_png() {
    let imgs = check("sqlite_png", Storage::Sqlite3);
    assert_eq!(imgs.len(), 3);
    for (i, m) in imgs.iter().enumerate() {
        let CameraMessage::Compressed(c) = m else { panic!() };
        let png = image::load_from_memory(&c.data).unwrap().into_luma8();
        assert_eq!(png.as_raw(), &mono8(i, 64));
    }
}

#[test]
fn single_storage_file_without_directory() {
    let p = bag_util::fixtures().join("bags/sqlite_rgb8/sqlite_rgb8.db3");
    let bag = Bag::open(&p).unwrap();
    assert!(bag.info.is_none());
    assert_eq!(bag.topics().len(), 3);
    assert_eq!(bag.messages(&["/camera/image_raw".into()]).unwrap().count(), 3);
    let p = bag_util::fixtures().join("bags/mcap_rgb8/mcap_rgb8.mcap");
    assert_eq!(Bag::open(&p).unwrap().messages(&[]).unwrap().count(), 12);
}
