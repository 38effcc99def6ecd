//! The node's log on `/rosout` (`rcl_interfaces/msg/Log`), as rcl does it: every record the
//! console gets (so `--ros-args --log-level` and `RUST_LOG` decide both) also goes to
//! `/rosout` under the node's logger name (`robot1.flow_docking` for `/robot1/flow_docking`),
//! stamped with the system time, with the source file and line.
//!
//! [`init`] installs a logger that wraps env_logger; while a node runs, [`attach`] hands it a
//! bounded queue that the node's loop drains into its `/rosout` publisher ([`Rosout`]).
//! Records are queued, never published from inside the logger: publishing logs in RustDDS,
//! which would re-enter it. Records of the DDS stack itself (`rustdds`, `ros2_client`) stay
//! on the console only. A full queue (1,000 records) drops the newest and counts them.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};

use crate::msgs;

/// Records waiting for the node's loop at most (rcl's /rosout history is 1,000 deep too).
pub const QUEUE: usize = 1000;

/// One record, as `/rosout` carries it.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    pub stamp: msgs::Time,
    /// rcl_interfaces/msg/Log level: DEBUG 10, INFO 20, WARN 30, ERROR 40 (trace is sent as
    /// DEBUG).
    pub level: u8,
    pub target: String,
    pub msg: String,
    pub file: String,
    pub line: u32,
}

static SINK: Mutex<Option<SyncSender<Record>>> = Mutex::new(None);
static DROPPED: AtomicU64 = AtomicU64::new(0);

/// The Log level of a `log` level.
pub fn level_code(l: log::Level) -> u8 {
    match l {
        log::Level::Error => 40,
        log::Level::Warn => 30,
        log::Level::Info => 20,
        log::Level::Debug | log::Level::Trace => 10,
    }
}

/// rcl's logger name of a node: the namespace without its leading `/`, `/` → `.`, then the
/// node's name (`/` → `flow_docking`, `/robot1` → `robot1.flow_docking`).
pub fn logger_name(namespace: &str, node: &str) -> String {
    let ns = namespace.trim_matches('/');
    if ns.is_empty() {
        node.to_string()
    } else {
        format!("{}.{node}", ns.replace('/', "."))
    }
}

/// Whether a record of `target` goes to /rosout (not the DDS stack's own).
fn forwarded(target: &str) -> bool {
    !["rustdds", "ros2_client", "mio", "polling", "async_io"]
        .iter()
        .any(|t| target == *t || target.starts_with(&format!("{t}::")))
}

struct Logger {
    inner: env_logger::Logger,
}

impl log::Log for Logger {
    fn enabled(&self, metadata: &log::Metadata) -> bool {
        self.inner.enabled(metadata)
    }

    fn log(&self, record: &log::Record) {
        if !self.inner.matches(record) {
            return;
        }
        self.inner.log(record);
        if !forwarded(record.target()) {
            return;
        }
        let Ok(guard) = SINK.lock() else { return };
        let Some(tx) = guard.as_ref() else { return };
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let r = Record {
            stamp: msgs::Time {
                sec: now.as_secs().min(i32::MAX as u64) as i32,
                nanosec: now.subsec_nanos(),
            },
            level: level_code(record.level()),
            target: record.target().to_string(),
            msg: record.args().to_string(),
            file: record.file().unwrap_or("").to_string(),
            line: record.line().unwrap_or(0),
        };
        if let Err(TrySendError::Full(_)) = tx.try_send(r) {
            DROPPED.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn flush(&self) {
        self.inner.flush();
    }
}

/// Installs the process logger: `builder`'s env_logger on the console, plus the /rosout queue
/// once a node [`attach`]es. Call once, as `env_logger::Builder::init` would be.
pub fn init(mut builder: env_logger::Builder) {
    let inner = builder.build();
    let max = inner.filter();
    if log::set_boxed_logger(Box::new(Logger { inner })).is_ok() {
        log::set_max_level(max);
    }
}

/// Starts queueing records for a node's /rosout publisher (replacing any earlier queue).
pub fn attach() -> Receiver<Record> {
    let (tx, rx) = sync_channel(QUEUE);
    if let Ok(mut g) = SINK.lock() {
        *g = Some(tx);
    }
    rx
}

/// Stops queueing (the node is shutting down).
pub fn detach() {
    if let Ok(mut g) = SINK.lock() {
        *g = None;
    }
}

/// Records dropped because the queue was full, since the process started.
pub fn dropped() -> u64 {
    DROPPED.load(Ordering::Relaxed)
}

/// `rcl_interfaces/msg/Log` of a record under `name`.
pub fn to_msg(r: Record, name: &str) -> msgs::Log {
    msgs::Log {
        stamp: r.stamp,
        level: r.level,
        name: name.to_string(),
        msg: r.msg,
        file: r.file,
        function: r.target,
        line: r.line,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logger_names_follow_rcl() {
        assert_eq!(logger_name("/", "flow_docking"), "flow_docking");
        assert_eq!(
            logger_name("/robot1", "flow_docking"),
            "robot1.flow_docking"
        );
        assert_eq!(logger_name("/a/b", "dock"), "a.b.dock");
    }

    #[test]
    fn the_dds_stack_stays_off_rosout() {
        assert!(!forwarded("rustdds"));
        assert!(!forwarded("rustdds::network::udp_sender"));
        assert!(!forwarded("ros2_client::node"));
        assert!(forwarded("flow_docking::ros::node"));
        assert!(forwarded("rustdds_like_but_not"));
    }

    #[test]
    fn levels_map_to_log_msg_codes() {
        assert_eq!(level_code(log::Level::Error), 40);
        assert_eq!(level_code(log::Level::Warn), 30);
        assert_eq!(level_code(log::Level::Info), 20);
        assert_eq!(level_code(log::Level::Debug), 10);
        assert_eq!(level_code(log::Level::Trace), 10);
    }
}
