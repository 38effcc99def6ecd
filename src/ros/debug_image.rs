//! `~/debug_image`: the input frame (rgb8) with the estimate drawn on it
//! ([`crate::plot::overlay`]: a subsampled arrow field coloured by validity, FOE and heading,
//! divergence patches, τ, state and reason), and [`DebugImageGate`], which decides per frame
//! whether to draw at all: only with `publish_debug_image`, only while a subscriber is matched,
//! and at most `debug_image_rate` times a second.
//!
//! # Who subscribes
//! ros2-client 0.12's `Publisher` hides its DataWriter, so the writer's own
//! `PublicationMatched` status is out of reach (and RustDDS 0.15.1's
//! `no_key::DataWriter::get_matched_subscriptions` is a panicking placeholder);
//! `Publisher::get_subscription_count` needs ros2-client's Spinner, which this node does not run.
//! The gate therefore follows the participant's status events for the debug writer's GUID —
//! `RemoteReaderMatched` (QoS-compatible matches only) adds a reader, `ReaderLost` and
//! `ParticipantLost` remove it — the same events the writer's `PublicationMatched` counts are
//! made from. It drains the participant's status channel (bounded; a Spinner would be the only
//! other consumer), so the node polls it on every tick.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use ros2_client::dds::rustdds::{
    DomainParticipant, DomainParticipantStatusEvent, DomainParticipantStatusListener, GUID,
    StatusEvented,
};

use crate::msgs;
use crate::pipeline::FrameImage;
use crate::plot::overlay::{self, Canvas, Overlay};

/// The debug image message for a frame, or `None` when the frame has no pixels.
pub fn render(header: &msgs::Header, img: &FrameImage, o: &Overlay) -> Option<msgs::Image> {
    let mut c = Canvas::from_frame(img)?;
    overlay::draw(&mut c, o);
    Some(msgs::Image {
        header: header.clone(),
        height: c.height,
        width: c.width,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: c.width * 3,
        data: c.data,
    })
}

/// Whether a frame's debug image is drawn: subscriber tracking plus the rate limit.
pub struct DebugImageGate {
    writer: GUID,
    listener: Option<DomainParticipantStatusListener>,
    readers: BTreeSet<GUID>,
    /// The nominal time slot of the last render (keeps the rate's phase under jitter).
    slot: Option<Instant>,
    renders: u64,
}

impl DebugImageGate {
    /// For the debug writer `writer`, following `participant`'s status events (`None`: only
    /// what [`DebugImageGate::on_event`] is told).
    pub fn new(writer: GUID, participant: Option<&DomainParticipant>) -> Self {
        Self {
            writer,
            listener: participant.map(DomainParticipant::status_listener),
            readers: BTreeSet::new(),
            slot: None,
            renders: 0,
        }
    }

    /// Takes the participant's pending status events (cheap when there are none).
    pub fn poll(&mut self) {
        let Some(l) = self.listener.take() else {
            return;
        };
        // Bounded: the channel holds at most a few thousand events.
        for _ in 0..10_000 {
            match l.try_recv_status() {
                Some(e) => self.on_event(&e),
                None => break,
            }
        }
        self.listener = Some(l);
    }

    /// One participant status event.
    pub fn on_event(&mut self, e: &DomainParticipantStatusEvent) {
        let before = self.readers.len();
        match e {
            DomainParticipantStatusEvent::RemoteReaderMatched {
                local_writer,
                remote_reader,
            } if *local_writer == self.writer => {
                self.readers.insert(*remote_reader);
            }
            DomainParticipantStatusEvent::ReaderLost { guid, .. } => {
                self.readers.remove(guid);
            }
            DomainParticipantStatusEvent::ParticipantLost { id, .. } => {
                self.readers.retain(|g| g.prefix != *id);
            }
            _ => {}
        }
        let after = self.readers.len();
        if before == 0 && after > 0 {
            log::info!("~/debug_image: a subscriber matched");
        } else if before > 0 && after == 0 {
            log::info!("~/debug_image: no subscriber left, nothing drawn");
            self.slot = None;
        }
    }

    /// Matched subscribers of the debug image.
    pub fn subscribers(&self) -> usize {
        self.readers.len()
    }

    /// Frames let through so far (each drawn unless it had no pixels).
    pub fn renders(&self) -> u64 {
        self.renders
    }

    /// Whether to render the frame arriving at `now`: somebody subscribes and the rate allows
    /// (`rate_hz` ≤ 0 or not finite: every frame). A `true` counts as a render.
    pub fn should_render(&mut self, now: Instant, rate_hz: f64) -> bool {
        self.poll();
        if self.readers.is_empty() {
            return false;
        }
        let fire = match (self.slot, period(rate_hz)) {
            (_, None) | (None, _) => Some(now),
            (Some(last), Some(p)) => {
                // A frame up to a tenth of a period early still takes the slot (frame-period
                // jitter would otherwise skip every other slot at rate = frame rate).
                let due = last.checked_add(p);
                match due {
                    Some(due) if now + p / 10 >= due => Some(match due.checked_add(p) {
                        // Keep the phase unless a whole period was missed.
                        Some(next) if now < next => due,
                        _ => now,
                    }),
                    _ => None,
                }
            }
        };
        match fire {
            Some(slot) => {
                self.slot = Some(slot);
                self.renders += 1;
                true
            }
            None => false,
        }
    }

    /// One line for /diagnostics.
    pub fn describe(&self) -> String {
        format!(
            "{} subscriber{}, {} rendered",
            self.subscribers(),
            if self.subscribers() == 1 { "" } else { "s" },
            self.renders
        )
    }
}

/// The render period at `rate_hz` (`None`: every frame).
fn period(rate_hz: f64) -> Option<Duration> {
    (rate_hz.is_finite() && rate_hz > 0.0)
        .then(|| Duration::try_from_secs_f64(1.0 / rate_hz).ok())
        .flatten()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::types::{Estimate, EstimatorKind, Foe, FoeStatus, Validity};
    use ros2_client::dds::rustdds::LostReason;

    fn guid(participant: u8, entity: u8) -> GUID {
        let mut b = [0u8; 16];
        b[0] = participant;
        b[15] = entity;
        GUID::from_bytes(b)
    }

    fn matched(w: GUID, r: GUID) -> DomainParticipantStatusEvent {
        DomainParticipantStatusEvent::RemoteReaderMatched {
            local_writer: w,
            remote_reader: r,
        }
    }

    #[test]
    fn draws_foe_and_patches_on_a_bgr_frame() {
        let data = vec![10u8; 64 * 48 * 3];
        let img = FrameImage::Raw {
            width: 64,
            height: 48,
            encoding: "bgr8",
            is_bigendian: false,
            step: 192,
            data: &data,
        };
        let mut e = Estimate::invalid(0.0, 0.0, EstimatorKind::Foe, Validity::Valid);
        e.foe = Foe {
            x: 32.0,
            y: 24.0,
            valid: true,
            status: FoeStatus::Ok,
        };
        let o = Overlay {
            estimate: Some(&e),
            ..Overlay::default()
        };
        let m = render(&msgs::Header::default(), &img, &o).unwrap();
        assert_eq!(
            (m.width, m.height, m.step, m.data.len()),
            (64, 48, 192, 64 * 48 * 3)
        );
        let px = |x: usize, y: usize| &m.data[(y * 64 + x) * 3..(y * 64 + x) * 3 + 3];
        assert_eq!(px(32, 24), &overlay::colour::FOE);
        assert_eq!(px(63, 47), &[10, 10, 10]);
        // mono16 goes through the library's decoder.
        let m16: Vec<u8> = (0..64 * 48).flat_map(|_| 1000u16.to_le_bytes()).collect();
        let img16 = FrameImage::Raw {
            width: 64,
            height: 48,
            encoding: "mono16",
            is_bigendian: false,
            step: 128,
            data: &m16,
        };
        let m = render(&msgs::Header::default(), &img16, &Overlay::default()).unwrap();
        assert_eq!(m.data[(47 * 64 + 63) * 3], (1000.0f32 / 257.0) as u8);
        // A short buffer is not read out of bounds: the canvas stays grey.
        let short = vec![0u8; 10];
        let bad = FrameImage::Raw {
            width: 64,
            height: 48,
            encoding: "rgb8",
            is_bigendian: false,
            step: 192,
            data: &short,
        };
        let m = render(&msgs::Header::default(), &bad, &Overlay::default()).unwrap();
        assert_eq!(m.data[(47 * 64 + 63) * 3], 128);
        // A bogus size on little data: no message (and no allocation of its size).
        let huge = FrameImage::Raw {
            width: 60_000,
            height: 60_000,
            encoding: "rgb8",
            is_bigendian: false,
            step: 180_000,
            data: &short,
        };
        assert!(render(&msgs::Header::default(), &huge, &o).is_none());
        // No pixels: no message.
        let none = FrameImage::Raw {
            width: 0,
            height: 48,
            encoding: "rgb8",
            is_bigendian: false,
            step: 0,
            data: &[],
        };
        assert!(render(&msgs::Header::default(), &none, &o).is_none());
    }

    #[test]
    fn nothing_is_rendered_without_a_matched_subscriber() {
        let (w, other) = (guid(1, 3), guid(1, 4));
        let mut g = DebugImageGate::new(w, None);
        let t0 = Instant::now();
        for k in 0..30 {
            assert!(!g.should_render(t0 + Duration::from_millis(33 * k), 0.0));
        }
        // A reader matched to another writer of ours does not count.
        g.on_event(&matched(other, guid(2, 7)));
        assert!(!g.should_render(t0 + Duration::from_secs(2), 0.0));
        assert_eq!(g.renders(), 0);
        g.on_event(&matched(w, guid(2, 7)));
        g.on_event(&matched(w, guid(3, 7)));
        assert_eq!(g.subscribers(), 2);
        assert!(g.should_render(t0 + Duration::from_secs(3), 0.0));
        // The reader is disposed; the other one's participant goes away.
        g.on_event(&DomainParticipantStatusEvent::ReaderLost {
            guid: guid(2, 7),
            reason: LostReason::Disposed,
        });
        assert_eq!(g.subscribers(), 1);
        g.on_event(&DomainParticipantStatusEvent::ParticipantLost {
            id: guid(3, 0).prefix,
            reason: LostReason::Disposed,
        });
        assert_eq!(g.subscribers(), 0);
        assert!(!g.should_render(t0 + Duration::from_secs(4), 0.0));
        assert_eq!(g.renders(), 1);
        assert_eq!(g.describe(), "0 subscribers, 1 rendered");
    }

    #[test]
    fn the_rate_limit_holds_under_jitter() {
        let w = guid(1, 3);
        let mut g = DebugImageGate::new(w, None);
        g.on_event(&matched(w, guid(2, 7)));
        let t0 = Instant::now();
        // 30 Hz frames with ±4 ms jitter for 10 s, rate 4 Hz: 40 renders (±1), at most 5 in
        // any second, never two within half a period.
        let mut fired = Vec::new();
        for k in 0..300u64 {
            let jitter = [4u64, 8, 1, 6, 0, 5][(k % 6) as usize];
            let t = t0 + Duration::from_millis(1000 + 33 * k + jitter);
            if g.should_render(t, 4.0) {
                fired.push(t);
            }
        }
        assert!((39..=41).contains(&fired.len()), "{} renders", fired.len());
        for (i, t) in fired.iter().enumerate() {
            let in_a_second = fired[i..]
                .iter()
                .take_while(|u| **u - *t < Duration::from_secs(1))
                .count();
            assert!(in_a_second <= 5, "{in_a_second} renders within 1 s");
        }
        assert!(
            fired
                .windows(2)
                .all(|p| p[1] - p[0] >= Duration::from_millis(125)),
            "{fired:?}"
        );
        assert_eq!(g.renders(), fired.len() as u64);
        // Rate 0: every frame; rate = frame rate: every frame despite the jitter.
        let mut g0 = DebugImageGate::new(w, None);
        g0.on_event(&matched(w, guid(2, 7)));
        let mut g30 = DebugImageGate::new(w, None);
        g30.on_event(&matched(w, guid(2, 7)));
        let (mut n0, mut n30) = (0, 0);
        for k in 0..90u64 {
            let jitter = [0u64, 3, 1][(k % 3) as usize];
            let t = t0 + Duration::from_millis(33 * k + jitter);
            n0 += g0.should_render(t, 0.0) as u32;
            n30 += g30.should_render(t, 1000.0 / 33.0) as u32;
        }
        assert_eq!((n0, n30), (90, 90));
        // A tiny rate renders once; a late frame after a long gap renders at once.
        let mut gs = DebugImageGate::new(w, None);
        gs.on_event(&matched(w, guid(2, 7)));
        assert!(gs.should_render(t0, 1e-12));
        assert!(!gs.should_render(t0 + Duration::from_secs(3600), 1e-12));
        assert!(gs.should_render(t0 + Duration::from_secs(3600), 1.0));
    }
}
