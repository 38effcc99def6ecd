//! QoS of every endpoint of the node, in one place.
//!
//! Matching rules that shape these choices (DDS request/offered): a best-effort reader matches
//! reliable and best-effort writers; a reliable reader never matches a best-effort writer. So
//! every *input* is best effort (it hears any driver), every *output* a robot acts on is
//! reliable (rclcpp's default `QoS(10)`), and depths are always explicit (ros2-client's default
//! depth is 1).

use std::time::Duration;

use ros2_client::QosProfile;
use ros2_client::qos::{Durability, History, Reliability, WhenFull};

/// Image reliability choice of the `image_qos.reliability` parameter.
pub fn reliability_from_param(s: &str) -> Reliability {
    match s {
        "reliable" => Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(20)),
        },
        _ => Reliability::BestEffort,
    }
}

/// Camera images and camera_info: sensor-data QoS (best effort by default, keep last `depth`).
pub fn sensor(depth: usize, reliability: Reliability) -> QosProfile {
    QosProfile::subscription_default()
        .reliability(reliability)
        .durability(Durability::Volatile)
        .history(History::KeepLast {
            depth: depth.max(1),
        })
}

/// Odometry subscription: best effort, keep last 10.
pub fn odometry() -> QosProfile {
    sensor(10, Reliability::BestEffort)
}

/// `/clock` subscription, as rclcpp's ClockQoS: best effort, keep last 1.
pub fn clock() -> QosProfile {
    sensor(1, Reliability::BestEffort)
}

/// Reliable output (cmd_vel, ~/tau, ~/status, /diagnostics): keep last 10. A full send window
/// waits at most 20 ms so one slow reader cannot stall the control loop.
pub fn reliable_output() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(20)),
        })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// Camera-like output (the simulated camera, ~/debug_image): reliable keep-last `depth`, which
/// matches best-effort and reliable readers alike (a best-effort writer would never match a
/// reliable reader such as rviz's default).
pub fn camera_output(depth: usize) -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Fail,
        })
        .durability(Durability::Volatile)
        .history(History::KeepLast {
            depth: depth.max(1),
        })
}

/// Services (requests and replies), as rmw's default service QoS: reliable, keep last 10.
pub fn service() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(100)),
        })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

/// `/parameter_events`, as rmw's parameter-events profile: reliable, volatile, keep last 1,000.
pub fn parameter_events() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(20)),
        })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 1000 })
}

/// `/rosout`, as rcl's rosout profile: reliable, transient local (a late rqt_console gets the
/// recent records), keep last 1,000, lifespan 10 s.
pub fn rosout() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(20)),
        })
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1000 })
        .lifespan(Some(Duration::from_secs(10)))
}

/// An action's status topic, as rcl_action's status profile: reliable, transient local (a
/// client that joins late hears the current goals), keep last 1.
pub fn action_status() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable {
            when_full: WhenFull::Wait(Duration::from_millis(20)),
        })
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 1 })
}
