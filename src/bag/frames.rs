//! Camera frames out of a bag: topic selection, decoding, camera_info and odometry association,
//! and ordering by header stamp. Shared by `replay`, the throughput benchmark and tests.

use std::collections::BTreeMap;

use crate::camera::Intrinsics;
use crate::msgs::{CameraInfo, CompressedImage, Image};

use super::decode::{CameraMessage, decode};
use super::{Bag, BagError, Messages, ReadStats, msgdefs};

/// Errors choosing topics or reading frames.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error("the bag has no sensor_msgs/Image or CompressedImage topic (topics: {0})")]
    NoImageTopic(String),
    #[error("the bag has several camera topics ({0}); choose one with --image-topic")]
    AmbiguousImageTopic(String),
    #[error("topic {name} is not in the bag (topics: {available})")]
    TopicNotFound { name: String, available: String },
    #[error("topic {topic} has type {type_name}, expected {expected}")]
    WrongType {
        topic: String,
        type_name: String,
        expected: String,
    },
}

/// The topics a replay reads.
#[derive(Clone, Debug, PartialEq)]
pub struct TopicSelection {
    pub image: String,
    /// True when `image` is a sensor_msgs/CompressedImage topic.
    pub compressed: bool,
    pub camera_info: Option<String>,
    pub odom: Option<String>,
}

impl TopicSelection {
    pub fn topics(&self) -> Vec<String> {
        let mut v = vec![self.image.clone()];
        v.extend(self.camera_info.iter().cloned());
        v.extend(self.odom.iter().cloned());
        v
    }
}

fn list(bag: &Bag) -> String {
    bag.topics()
        .iter()
        .map(|t| format!("{} [{}]", t.name, t.type_name))
        .collect::<Vec<_>>()
        .join(", ")
}

fn require(bag: &Bag, name: &str, types: &[&str]) -> Result<String, FrameError> {
    let t = bag.topic(name).ok_or_else(|| FrameError::TopicNotFound {
        name: name.into(),
        available: list(bag),
    })?;
    if !types.contains(&t.type_name.as_str()) {
        return Err(FrameError::WrongType {
            topic: name.into(),
            type_name: t.type_name.clone(),
            expected: types.join(" or "),
        });
    }
    Ok(t.type_name.clone())
}

/// Chooses the image, camera_info and odometry topics: the ones named, else by type.
///
/// Automatic image choice: the only Image/CompressedImage topic; when a raw topic `X` and its
/// `image_transport` sibling `X/compressed` both exist (one camera), the raw one. Automatic
/// camera_info: `<namespace of the image topic>/camera_info` if present, else the only
/// CameraInfo topic. Automatic odometry: the only nav_msgs/Odometry topic.
pub fn select_topics(
    bag: &Bag,
    image: Option<&str>,
    camera_info: Option<&str>,
    odom: Option<&str>,
) -> Result<TopicSelection, FrameError> {
    let image_types = [msgdefs::IMAGE, msgdefs::COMPRESSED_IMAGE];
    let (image, ty) = match image {
        Some(n) => (n.to_string(), require(bag, n, &image_types)?),
        None => {
            let cands: Vec<_> = bag
                .topics()
                .iter()
                .filter(|t| image_types.contains(&t.type_name.as_str()))
                .collect();
            let raw: Vec<_> = cands
                .iter()
                .filter(|t| t.type_name == msgdefs::IMAGE)
                .collect();
            let pick = match cands.len() {
                0 => return Err(FrameError::NoImageTopic(list(bag))),
                1 => cands[0],
                _ => {
                    // one camera: raw X plus X/compressed (or other transports of X)
                    let one_cam = raw.len() == 1
                        && cands.iter().all(|t| {
                            t.name == raw[0].name
                                || t.name.starts_with(&format!("{}/", raw[0].name))
                        });
                    if one_cam {
                        raw[0]
                    } else {
                        return Err(FrameError::AmbiguousImageTopic(
                            cands
                                .iter()
                                .map(|t| t.name.clone())
                                .collect::<Vec<_>>()
                                .join(", "),
                        ));
                    }
                }
            };
            (pick.name.clone(), pick.type_name.clone())
        }
    };
    let compressed = ty == msgdefs::COMPRESSED_IMAGE;
    let camera_info = match camera_info {
        Some(n) => {
            require(bag, n, &[msgdefs::CAMERA_INFO])?;
            Some(n.to_string())
        }
        None => {
            let base = if compressed {
                image.rsplit_once('/').map_or("", |x| x.0)
            } else {
                image.as_str()
            };
            let ns = base.rsplit_once('/').map_or("", |x| x.0);
            let sibling = format!("{ns}/camera_info");
            let infos = bag.topics_of_type(msgdefs::CAMERA_INFO);
            if infos.iter().any(|t| t.name == sibling) {
                Some(sibling)
            } else if infos.len() == 1 {
                Some(infos[0].name.clone())
            } else {
                None
            }
        }
    };
    let odom = match odom {
        Some(n) => {
            require(bag, n, &[msgdefs::ODOMETRY])?;
            Some(n.to_string())
        }
        None => {
            let o = bag.topics_of_type(msgdefs::ODOMETRY);
            if o.len() == 1 {
                Some(o[0].name.clone())
            } else {
                None
            }
        }
    };
    Ok(TopicSelection {
        image,
        compressed,
        camera_info,
        odom,
    })
}

/// An image as a frame needs it (a raw sensor_msgs/Image layout; compressed images are
/// decoded into `mono8` or `rgb8`).
#[derive(Clone, Debug, PartialEq)]
pub struct RawImage {
    pub width: u32,
    pub height: u32,
    pub encoding: String,
    pub is_bigendian: bool,
    pub step: u32,
    pub data: Vec<u8>,
}

impl RawImage {
    pub fn from_image(m: Image) -> Self {
        Self {
            width: m.width,
            height: m.height,
            encoding: m.encoding,
            is_bigendian: m.is_bigendian != 0,
            step: m.step,
            data: m.data,
        }
    }

    /// Decompresses a CompressedImage by the pipeline's one rule
    /// ([`crate::vision::decode::decompress`]: mono8 for grey sources, rgb8 otherwise).
    pub fn from_compressed(m: &CompressedImage) -> Result<Self, String> {
        let d = crate::vision::decode::decompress(&m.format, &m.data).map_err(|e| e.to_string())?;
        Ok(Self {
            width: d.width,
            height: d.height,
            encoding: d.encoding.into(),
            is_bigendian: false,
            step: d.step,
            data: d.data,
        })
    }
}

/// One camera frame from the bag with what was known when it was taken.
#[derive(Clone, Debug)]
pub struct BagFrame {
    /// 0-based index among the frames delivered.
    pub index: usize,
    /// Header stamp in seconds (log time when the header stamp is zero).
    pub stamp: f64,
    /// The same stamp in integer ns since the epoch (exact; for output).
    pub stamp_ns: i64,
    pub log_time: i64,
    pub image: RawImage,
    /// From the latest camera_info (or the first one, for images before it).
    pub intrinsics: Option<Intrinsics>,
    /// Forward speed (m/s) of the latest odometry message, if any.
    pub measured_speed: Option<f64>,
}

impl BagFrame {
    /// The pipeline's view of this frame (the one path every frame takes).
    pub fn as_frame(&self) -> crate::pipeline::Frame<'_> {
        crate::pipeline::Frame {
            stamp: self.stamp,
            image: crate::pipeline::FrameImage::Raw {
                width: self.image.width,
                height: self.image.height,
                encoding: &self.image.encoding,
                is_bigendian: self.image.is_bigendian,
                step: self.image.step,
                data: &self.image.data,
            },
            intrinsics: self.intrinsics,
            measured_speed: self.measured_speed,
        }
    }
}

/// Per-run counts of what could not be used.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameStats {
    pub images: u64,
    pub decode_errors: u64,
    pub bad_camera_info: u64,
    pub dropped_out_of_order: u64,
    pub zero_stamps: u64,
    pub camera_info_messages: u64,
    pub odom_messages: u64,
    pub read: ReadStats,
}

/// Images reordered by header stamp within this window (frames).
pub const STAMP_WINDOW: usize = 4;

/// Streams [`BagFrame`]s from a bag in header-stamp order.
///
/// Images arrive in log-time order; a small window ([`STAMP_WINDOW`]) sorts them by header
/// stamp, and an image whose stamp is not after the last delivered one is dropped and
/// counted (a duplicate or a frame too late to use). Messages that cannot be decoded are
/// counted and logged (the first few, then every 100th), and reading goes on.
pub struct FrameReader {
    msgs: Messages,
    sel: TopicSelection,
    intrinsics: Option<Intrinsics>,
    /// Camera model from P without distortion (rectified images), else K and D.
    rectified: bool,
    speed: Option<f64>,
    window: BTreeMap<(i64, u64), BagFrame>,
    seq: u64,
    next_index: usize,
    last_stamp: Option<f64>,
    pub stats: FrameStats,
    done: bool,
}

fn rate_limited(count: u64) -> bool {
    count <= 5 || count.is_multiple_of(100)
}

impl FrameReader {
    /// Reads the selection's frames, the camera model from camera_info's K and D (see
    /// [`Self::rectified`] for images that are already rectified).
    pub fn new(bag: &Bag, sel: TopicSelection) -> Result<FrameReader, FrameError> {
        Self::with_model(bag, sel, false)
    }

    /// As [`Self::new`], for rectified images (`camera.rectified`): the camera model from
    /// camera_info's P, without distortion (`CameraInfo::camera_model`).
    pub fn rectified(bag: &Bag, sel: TopicSelection) -> Result<FrameReader, FrameError> {
        Self::with_model(bag, sel, true)
    }

    fn with_model(
        bag: &Bag,
        sel: TopicSelection,
        rectified: bool,
    ) -> Result<FrameReader, FrameError> {
        // The first camera_info, for images recorded before it (drivers often publish the
        // info just after the image).
        let mut intrinsics = None;
        let mut stats = FrameStats::default();
        if let Some(ci) = &sel.camera_info {
            for m in bag.messages(std::slice::from_ref(ci))? {
                if let Ok(CameraMessage::Info(info)) = decode(&m) {
                    match info.camera_model(rectified) {
                        Ok(k) => {
                            intrinsics = Some(k);
                            break;
                        }
                        Err(e) => {
                            stats.bad_camera_info += 1;
                            log::warn!("{ci}: unusable camera_info ({e}); trying the next one");
                        }
                    }
                }
            }
            if intrinsics.is_none() {
                log::warn!(
                    "{ci}: no usable camera_info; the pipeline falls back to the camera.* parameters"
                );
            }
        } else {
            log::warn!("no camera_info topic; the pipeline falls back to the camera.* parameters");
        }
        let msgs = bag.messages(&sel.topics())?;
        Ok(FrameReader {
            msgs,
            sel,
            intrinsics,
            rectified,
            speed: None,
            window: BTreeMap::new(),
            seq: 0,
            next_index: 0,
            last_stamp: None,
            stats,
            done: false,
        })
    }

    pub fn selection(&self) -> &TopicSelection {
        &self.sel
    }

    fn pull(&mut self) {
        while !self.done && self.window.len() < STAMP_WINDOW {
            let Some(m) = self.msgs.next() else {
                self.done = true;
                break;
            };
            let decoded = match decode(&m) {
                Ok(d) => d,
                Err(e) => {
                    if *m.topic == *self.sel.image {
                        self.stats.decode_errors += 1;
                        if rate_limited(self.stats.decode_errors) {
                            log::warn!("skipping image #{}: {e}", self.stats.decode_errors);
                        }
                    } else {
                        self.stats.bad_camera_info += 1;
                        if rate_limited(self.stats.bad_camera_info) {
                            log::warn!("skipping message: {e}");
                        }
                    }
                    continue;
                }
            };
            let image = match decoded {
                CameraMessage::Info(info) => {
                    self.stats.camera_info_messages += 1;
                    self.on_info(&info);
                    continue;
                }
                CameraMessage::Odometry(o) => {
                    self.stats.odom_messages += 1;
                    let v = o.twist.twist.linear.x;
                    self.speed = v.is_finite().then_some(v);
                    continue;
                }
                CameraMessage::Image(im) => (im.header.stamp, RawImage::from_image(im)),
                CameraMessage::Compressed(c) => match RawImage::from_compressed(&c) {
                    Ok(r) => (c.header.stamp, r),
                    Err(e) => {
                        self.stats.decode_errors += 1;
                        if rate_limited(self.stats.decode_errors) {
                            log::warn!("skipping compressed image at {} ns: {e}", m.log_time);
                        }
                        continue;
                    }
                },
            };
            let (stamp, raw) = image;
            self.stats.images += 1;
            let mut stamp_ns = stamp.sec as i64 * 1_000_000_000 + stamp.nanosec as i64;
            if stamp.sec == 0 && stamp.nanosec == 0 {
                self.stats.zero_stamps += 1;
                if self.stats.zero_stamps == 1 {
                    log::warn!(
                        "{}: images have no header stamp; using the bag's log time",
                        self.sel.image
                    );
                }
                stamp_ns = m.log_time;
            }
            self.seq += 1;
            let frame = BagFrame {
                index: 0,
                stamp: stamp_ns as f64 * 1e-9,
                stamp_ns,
                log_time: m.log_time,
                image: raw,
                intrinsics: self.intrinsics,
                measured_speed: self.speed,
            };
            self.window.insert((stamp_ns, self.seq), frame);
        }
    }

    fn on_info(&mut self, info: &CameraInfo) {
        match info.camera_model(self.rectified) {
            Ok(k) => self.intrinsics = Some(k),
            Err(e) => {
                self.stats.bad_camera_info += 1;
                if rate_limited(self.stats.bad_camera_info) {
                    log::warn!("unusable camera_info ({e}); keeping the previous one");
                }
            }
        }
    }

    /// Damage counts of the underlying bag reading.
    pub fn read_stats(&self) -> ReadStats {
        self.msgs.stats()
    }
}

impl Iterator for FrameReader {
    type Item = BagFrame;

    fn next(&mut self) -> Option<BagFrame> {
        loop {
            self.pull();
            let (_, mut f) = self.window.pop_first()?;
            if self.last_stamp.is_some_and(|l| f.stamp <= l) {
                self.stats.dropped_out_of_order += 1;
                if rate_limited(self.stats.dropped_out_of_order) {
                    log::warn!(
                        "dropping image stamped {:.6} s: not after the previous image",
                        f.stamp
                    );
                }
                continue;
            }
            self.last_stamp = Some(f.stamp);
            f.index = self.next_index;
            self.next_index += 1;
            self.stats.read = self.msgs.stats();
            return Some(f);
        }
    }
}
