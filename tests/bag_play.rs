//! `play` over DDS: a subscriber in this process receives the fixture bag's images and
//! camera_info with their recorded content and spacing. DDS stays on loopback: tests/run.sh
//! runs the suite in a private network namespace, and the participants here are
//! localhost-only on a private domain regardless.

mod bag_util;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use flow_docking::app::play::{PlayOptions, play};
use flow_docking::bag::Bag;
use flow_docking::bag::decode::{CameraMessage, decode};
use flow_docking::msgs::{CameraInfo, Image};
use ros2_client::qos::{Durability, History, Reliability};
use ros2_client::{Context, MessageTypeName, Name, NodeName, NodeOptions, QosProfile};

const DOMAIN: u16 = 87;

#[test]
fn play_publishes_recorded_images_with_recorded_timing() {
    let dp = rustdds::DomainParticipantBuilder::new(DOMAIN)
        .with_only_networks([std::net::Ipv4Addr::LOCALHOST])
        .build()
        .unwrap();
    let ctx = Context::from_domain_participant(dp).unwrap();
    let mut node = ctx
        .new_node(NodeName::new("/", "play_test").unwrap(), NodeOptions::new())
        .unwrap();
    let qos = QosProfile::subscription_default()
        .reliability(Reliability::Reliable {
            when_full: ros2_client::qos::WhenFull::Block,
        })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 20 });
    let ti = node
        .create_topic(
            &Name::parse("/replayed/image").unwrap(),
            MessageTypeName::new("sensor_msgs", "Image"),
            &qos,
        )
        .unwrap();
    let tc = node
        .create_topic(
            &Name::parse("/camera/camera_info").unwrap(),
            MessageTypeName::new("sensor_msgs", "CameraInfo"),
            &qos,
        )
        .unwrap();
    let si = node
        .create_subscription::<Image>(&ti, Some(qos.clone()))
        .unwrap();
    let sc = node
        .create_subscription::<CameraInfo>(&tc, Some(qos.clone()))
        .unwrap();

    let bag_path = bag_util::fixtures().join("bags/mcap_rgb8");
    let stop = Arc::new(AtomicBool::new(false));
    let opts = PlayOptions {
        rate: 1.0,
        remaps: vec![("/camera/image_raw".into(), "/replayed/image".into())],
        domain_id: DOMAIN,
        localhost_only: true,
        delay: Duration::from_millis(300),
        wait_for_subscribers: true,
        subscriber_timeout: Duration::from_secs(20),
        stop: stop.clone(),
        ..Default::default()
    };
    let player = std::thread::spawn(move || play(&Bag::open(bag_path).unwrap(), &opts).unwrap());

    let mut images: Vec<(Instant, Image)> = Vec::new();
    let mut infos = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    while (images.len() < 4 || infos.len() < 4) && Instant::now() < deadline {
        while let Ok(Some((m, _))) = si.take() {
            images.push((Instant::now(), m));
        }
        while let Ok(Some((m, _))) = sc.take() {
            infos.push(m);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let summary = player.join().unwrap();
    assert_eq!(summary.published.get("/camera/image_raw"), Some(&4));
    assert_eq!(images.len(), 4, "images received");
    assert_eq!(infos.len(), 4, "camera_info received");
    // content as recorded
    let bag = Bag::open(bag_util::fixtures().join("bags/mcap_rgb8")).unwrap();
    let recorded: Vec<Image> = bag
        .messages(&["/camera/image_raw".into()])
        .unwrap()
        .filter_map(|m| match decode(&m).unwrap() {
            CameraMessage::Image(i) => Some(i),
            _ => None,
        })
        .collect();
    for ((_, got), want) in images.iter().zip(&recorded) {
        assert_eq!(got, want);
    }
    assert_eq!(infos[0].k[0], 58.5);
    // recorded spacing 0.1 s: playback cannot be faster than the schedule
    let span = images[3].0 - images[0].0;
    assert!(
        span >= Duration::from_millis(280),
        "4 frames at 10 Hz span ≥ 0.3 s, got {span:?}"
    );
    assert!(span < Duration::from_secs(3), "{span:?}");
}

#[test]
fn play_rejects_bad_options() {
    let bag = Bag::open(bag_util::fixtures().join("bags/mcap_rgb8")).unwrap();
    let o = PlayOptions {
        rate: 0.0,
        localhost_only: true,
        domain_id: DOMAIN,
        ..Default::default()
    };
    assert!(play(&bag, &o).is_err());
    let o = PlayOptions {
        topics: vec!["/odom".into()],
        localhost_only: true,
        domain_id: DOMAIN,
        ..Default::default()
    };
    assert!(
        play(&bag, &o).is_err(),
        "odometry is not a camera topic unless include_odom"
    );
}
