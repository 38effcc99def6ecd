//! `flow_docking play`: publishes a bag's camera topics on DDS with their recorded timing, like
//! `ros2 bag play`, so the live node can be run on recorded data without a ROS 2 install.
//!
//! Published: every sensor_msgs/Image, CompressedImage and CameraInfo topic (and, with
//! `include_odom`, nav_msgs/Odometry), each message at `start + (log_time − t0) / rate` on the
//! wall clock. Messages are decoded from the recorded CDR into the [`crate::msgs`] structs (the
//! types the node itself uses) and published as such: the content is the recorded one, and
//! `restamp` can replace header stamps with the publishing time for nodes that check image
//! age against their own clock. QoS: reliable, volatile, keep-last 10 — it matches
//! best-effort and reliable subscribers alike.
//!
//! DDS: domain `ROS_DOMAIN_ID` (default 0); `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST|OFF` or
//! `ROS_LOCALHOST_ONLY=1` keep discovery and traffic on the loopback interface.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions, Publisher, QosProfile};

use crate::msgs::{CameraInfo, CompressedImage, Image, Odometry, Time};

use crate::bag::decode::{CameraMessage, decode};
use crate::bag::{Bag, msgdefs};

/// Options of [`play`].
#[derive(Clone, Debug)]
pub struct PlayOptions {
    /// Playback speed factor (> 0; 2 = twice as fast).
    pub rate: f64,
    /// Start again at the end until stopped.
    pub looping: bool,
    /// Replace header stamps by the wall-clock publishing time.
    pub restamp: bool,
    /// Also publish nav_msgs/Odometry topics.
    pub include_odom: bool,
    /// Only these topics (empty: every camera topic).
    pub topics: Vec<String>,
    /// Topic remaps `from → to` (ROS `-r from:=to`).
    pub remaps: Vec<(String, String)>,
    pub domain_id: u16,
    pub localhost_only: bool,
    /// Wait this long after creating the publishers (discovery) before the first message.
    pub delay: Duration,
    /// Before playing, wait (up to `subscriber_timeout`) until every published topic has a
    /// matched subscriber, so that nothing is sent before the node listens.
    pub wait_for_subscribers: bool,
    pub subscriber_timeout: Duration,
    /// Keep the publishers alive this long after the last message, so that reliable
    /// subscribers can still get retransmissions of the last samples.
    pub linger: Duration,
    /// Set to stop playing (e.g. from a Ctrl-C handler).
    pub stop: Arc<AtomicBool>,
}

impl Default for PlayOptions {
    fn default() -> Self {
        Self {
            rate: 1.0,
            looping: false,
            restamp: false,
            include_odom: false,
            topics: Vec::new(),
            remaps: Vec::new(),
            domain_id: 0,
            localhost_only: false,
            delay: Duration::from_millis(500),
            wait_for_subscribers: false,
            subscriber_timeout: Duration::from_secs(30),
            linger: Duration::from_secs(1),
            stop: Arc::new(AtomicBool::new(false)),
        }
    }
}

impl PlayOptions {
    fn remap(&self, topic: &str) -> String {
        self.remaps
            .iter()
            .find(|(a, _)| a == topic)
            .map_or_else(|| topic.to_string(), |(_, b)| b.clone())
    }
}

/// Counts of a finished [`play`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlaySummary {
    pub published: HashMap<String, u64>,
    pub decode_errors: u64,
    pub publish_errors: u64,
    pub loops: u64,
    /// Largest lateness of a publication behind its schedule (s).
    pub max_lag_s: f64,
}

enum Pub {
    Image(Publisher<Image>),
    Compressed(Publisher<CompressedImage>),
    Info(Publisher<CameraInfo>),
    Odom(Publisher<Odometry>),
}

impl Pub {
    fn subscribers(&self, node: &ros2_client::Node) -> usize {
        match self {
            Pub::Image(p) => p.get_subscription_count(node),
            Pub::Compressed(p) => p.get_subscription_count(node),
            Pub::Info(p) => p.get_subscription_count(node),
            Pub::Odom(p) => p.get_subscription_count(node),
        }
    }
}

fn qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(50)),
        })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

fn split_type(t: &str) -> Option<(&str, &str)> {
    let mut it = t.split('/');
    match (it.next(), it.next(), it.next()) {
        (Some(p), Some("msg"), Some(n)) => Some((p, n)),
        _ => None,
    }
}

/// Plays `bag` (see the module docs). Returns when the bag ends (or, looping, when stopped).
pub fn play(bag: &Bag, opts: &PlayOptions) -> anyhow::Result<PlaySummary> {
    anyhow::ensure!(
        opts.rate.is_finite() && opts.rate > 0.0,
        "--rate must be > 0, got {}",
        opts.rate
    );
    let mut wanted_types = vec![
        msgdefs::IMAGE,
        msgdefs::COMPRESSED_IMAGE,
        msgdefs::CAMERA_INFO,
    ];
    if opts.include_odom {
        wanted_types.push(msgdefs::ODOMETRY);
    }
    let topics: Vec<_> = bag
        .topics()
        .iter()
        .filter(|t| wanted_types.contains(&t.type_name.as_str()))
        .filter(|t| opts.topics.is_empty() || opts.topics.contains(&t.name))
        .cloned()
        .collect();
    for t in &opts.topics {
        anyhow::ensure!(
            topics.iter().any(|x| &x.name == t),
            "topic {t} is not a camera topic of the bag"
        );
    }
    anyhow::ensure!(!topics.is_empty(), "the bag has no camera topics to play");
    let ctx = crate::ros::node::make_context(opts.domain_id, opts.localhost_only)?;
    let mut node = ctx
        .new_node(
            NodeName::new("/", "flow_docking_play").map_err(|e| anyhow::anyhow!("{e}"))?,
            NodeOptions::new(),
        )
        .map_err(|e| anyhow::anyhow!("ROS node: {e:?}"))?;
    // The spinner tracks matched subscriptions (and stops when the node is dropped).
    let spinner = node
        .spinner()
        .map_err(|e| anyhow::anyhow!("ROS spinner: {e:?}"))?;
    std::thread::Builder::new()
        .name("play-spinner".into())
        .spawn(move || {
            if let Err(e) = smol::block_on(spinner.spin()) {
                log::warn!("spinner stopped: {e:?}");
            }
        })?;
    let mut pubs: HashMap<String, Pub> = HashMap::new();
    for t in &topics {
        let out = opts.remap(&t.name);
        let (pkg, name) =
            split_type(&t.type_name).ok_or_else(|| anyhow::anyhow!("bad type {}", t.type_name))?;
        let n = Name::parse(&out).map_err(|e| anyhow::anyhow!("topic name {out:?}: {e}"))?;
        let topic = node
            .create_topic(&n, MessageTypeName::new(pkg, name), &qos())
            .map_err(|e| anyhow::anyhow!("topic {out}: {e:?}"))?;
        let err = |e| anyhow::anyhow!("publisher {out}: {e:?}");
        let p = match t.type_name.as_str() {
            msgdefs::IMAGE => Pub::Image(node.create_publisher(&topic, None).map_err(err)?),
            msgdefs::COMPRESSED_IMAGE => {
                Pub::Compressed(node.create_publisher(&topic, None).map_err(err)?)
            }
            msgdefs::CAMERA_INFO => Pub::Info(node.create_publisher(&topic, None).map_err(err)?),
            _ => Pub::Odom(node.create_publisher(&topic, None).map_err(err)?),
        };
        log::info!(
            "publishing {} [{}]{}",
            out,
            t.type_name,
            if out != t.name {
                format!(" (from {})", t.name)
            } else {
                String::new()
            }
        );
        pubs.insert(t.name.clone(), p);
    }
    let names: Vec<String> = topics.iter().map(|t| t.name.clone()).collect();
    let mut summary = PlaySummary::default();
    if opts.wait_for_subscribers {
        let deadline = Instant::now() + opts.subscriber_timeout;
        loop {
            let missing: Vec<&str> = pubs
                .iter()
                .filter(|(_, p)| p.subscribers(&node) == 0)
                .map(|(t, _)| t.as_str())
                .collect();
            if missing.is_empty() {
                break;
            }
            if Instant::now() >= deadline || opts.stop.load(Ordering::Relaxed) {
                log::warn!(
                    "no subscriber on {} after {:?}; playing anyway",
                    missing.join(", "),
                    opts.subscriber_timeout
                );
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    sleep_until(Instant::now() + opts.delay, &opts.stop);
    loop {
        let mut t0: Option<i64> = None;
        let start = Instant::now();
        for m in bag.messages(&names)? {
            if opts.stop.load(Ordering::Relaxed) {
                break;
            }
            let first = *t0.get_or_insert(m.log_time);
            let due = start
                + Duration::from_secs_f64(((m.log_time - first).max(0) as f64 * 1e-9) / opts.rate);
            sleep_until(due, &opts.stop);
            let lag = Instant::now().saturating_duration_since(due).as_secs_f64();
            summary.max_lag_s = summary.max_lag_s.max(lag);
            let decoded = match decode(&m) {
                Ok(d) => d,
                Err(e) => {
                    summary.decode_errors += 1;
                    if summary.decode_errors <= 5 || summary.decode_errors.is_multiple_of(100) {
                        log::warn!("not publishing: {e}");
                    }
                    continue;
                }
            };
            let now = restamp_time();
            let r = match (pubs.get(&*m.topic), decoded) {
                (Some(Pub::Image(p)), CameraMessage::Image(mut x)) => {
                    if opts.restamp {
                        x.header.stamp = now;
                    }
                    p.publish(x).map_err(|e| format!("{e:?}"))
                }
                (Some(Pub::Compressed(p)), CameraMessage::Compressed(mut x)) => {
                    if opts.restamp {
                        x.header.stamp = now;
                    }
                    p.publish(x).map_err(|e| format!("{e:?}"))
                }
                (Some(Pub::Info(p)), CameraMessage::Info(mut x)) => {
                    if opts.restamp {
                        x.header.stamp = now;
                    }
                    p.publish(*x).map_err(|e| format!("{e:?}"))
                }
                (Some(Pub::Odom(p)), CameraMessage::Odometry(mut x)) => {
                    if opts.restamp {
                        x.header.stamp = now;
                    }
                    p.publish(*x).map_err(|e| format!("{e:?}"))
                }
                _ => Err("message type does not match its topic".to_string()),
            };
            match r {
                Ok(()) => *summary.published.entry(m.topic.to_string()).or_default() += 1,
                Err(e) => {
                    summary.publish_errors += 1;
                    if summary.publish_errors <= 5 || summary.publish_errors.is_multiple_of(100) {
                        log::warn!("publishing on {} failed: {e}", m.topic);
                    }
                }
            }
        }
        summary.loops += 1;
        if !opts.looping || opts.stop.load(Ordering::Relaxed) {
            break;
        }
    }
    sleep_until(Instant::now() + opts.linger, &opts.stop);
    Ok(summary)
}

fn restamp_time() -> Time {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    Time::from_nanos(d.as_nanos() as i64)
}

/// Sleeps until `t` in slices of ≤ 50 ms so that `stop` is honoured promptly.
fn sleep_until(t: Instant, stop: &AtomicBool) {
    loop {
        let now = Instant::now();
        if now >= t || stop.load(Ordering::Relaxed) {
            return;
        }
        std::thread::sleep((t - now).min(Duration::from_millis(50)));
    }
}

/// Options of `flow_docking play`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// rosbag2 directory, or a single .mcap / .db3 file.
    pub bag: std::path::PathBuf,
    /// Playback speed factor (2 = twice as fast).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Play again from the start at the end, until Ctrl-C.
    #[arg(long = "loop")]
    pub looping: bool,
    /// Stamp headers with the publishing time instead of the recorded stamps.
    #[arg(long)]
    pub restamp: bool,
    /// Also publish nav_msgs/Odometry topics.
    #[arg(long)]
    pub include_odom: bool,
    /// Only these topics (repeatable).
    #[arg(long = "topic")]
    pub topics: Vec<String>,
    /// Seconds to wait for subscribers to be discovered before the first message.
    #[arg(long, default_value_t = 0.5)]
    pub delay: f64,
    /// Before playing, wait (up to 30 s) until every topic has a matched subscriber.
    #[arg(long)]
    pub wait_for_subscribers: bool,
    /// `--ros-args -r from:=to ...`; ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE are honoured.
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    pub ros_args: Vec<String>,
}

/// `flow_docking play`: publishes the bag, then prints what was sent.
pub fn main(a: Args) -> anyhow::Result<()> {
    if let Some(first) = a.ros_args.first().filter(|f| *f != "--ros-args") {
        anyhow::bail!("unexpected argument {first:?} (ROS 2 arguments go after --ros-args)");
    }
    anyhow::ensure!(
        a.delay.is_finite() && a.delay >= 0.0,
        "--delay must be >= 0"
    );
    let mut opts = PlayOptions {
        rate: a.rate,
        looping: a.looping,
        restamp: a.restamp,
        include_odom: a.include_odom,
        topics: a.topics,
        delay: Duration::from_secs_f64(a.delay),
        wait_for_subscribers: a.wait_for_subscribers,
        ..Default::default()
    };
    // The node's parser: ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE and `-r` remaps.
    let ros = crate::ros::args::RosArgs::from_env_and_args(&a.ros_args)?;
    for n in &ros.notes {
        log::warn!("{n}");
    }
    opts.domain_id = ros.domain_id;
    opts.localhost_only = ros.localhost_only;
    opts.remaps = ros.remaps;
    let stop = opts.stop.clone();
    ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))?;
    let bag = Bag::open(&a.bag)?;
    let s = play(&bag, &opts)?;
    let mut topics: Vec<_> = s.published.iter().collect();
    topics.sort();
    for (t, n) in topics {
        println!("{t}: {n} messages");
    }
    println!(
        "loops {}, decode errors {}, publish errors {}, max lag {:.1} ms",
        s.loops,
        s.decode_errors,
        s.publish_errors,
        s.max_lag_s * 1e3
    );
    Ok(())
}
