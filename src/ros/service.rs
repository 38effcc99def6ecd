//! One ROS 2 service server that answers both request/reply layouts found on the wire, chosen
//! per request: Fast DDS's "enhanced" layout (rmw_fastrtps_cpp, the Jazzy default) and Cyclone
//! DDS's header-in-payload layout (rmw_cyclonedds_cpp). Every service of the node (`~/start`,
//! `~/stop`, the six parameter services, the action services) is one [`Service`].
//!
//! # The two layouts
//! Both use the DDS topics `rq/<service>Request` and `rr/<service>Reply` (e.g.
//! `rq/robot1/flow_docking/startRequest`), the type names `<pkg>::srv::dds_::<Srv>_Request_` /
//! `_Response_`, rmw's service QoS (reliable, volatile, keep last 10, [`super::qos::service`])
//! and plain CDR (XCDR1). They differ in where the identity of a call travels:
//!
//! * **Enhanced (Fast DDS).** The payload is the request struct alone. The identity is in the
//!   RTPS inline QoS: the client sets `related_sample_identity` (PID 0x0083, repeated as
//!   0x800f) to *the GUID of its own reply reader* with sequence number UNKNOWN; the number the
//!   client waits for is the RTPS writer sequence number (writerSN) of the request DATA. The
//!   reply is the response struct alone, with `related_sample_identity = (that reader GUID,
//!   request writerSN)`; a Fast DDS client keeps a reply only if the GUID is its reply reader
//!   (or its request writer) and the number is a pending request. So: reply with the
//!   request's writerSN, never with the UNKNOWN number the request carried.
//! * **Cyclone.** The payload starts with a 16-byte header, `uint64 guid; int64 seq` in the
//!   payload's byte order (little endian in practice), then the request struct (the header is
//!   8-aligned, so the body's CDR alignment is unchanged). `guid` is a local instance handle
//!   of the client's request writer, `seq` a process-wide counter — neither is an RTPS
//!   identity, there is no inline QoS. The reply carries the same header **echoed unchanged**
//!   before the response struct; a Cyclone client keeps a reply only if the header's `guid`
//!   is its own, and matches `seq` to its pending requests.
//!
//! # Detection, per request
//! The first two bytes of every RTPS GUID prefix are the vendor id (a DDSI-RTPS convention
//! Fast DDS, Cyclone DDS and RustDDS all follow), and the request's DATA comes with its
//! writer's GUID. In order:
//! 1. vendor `01.10` (Eclipse Cyclone DDS) → Cyclone layout (a payload shorter than the
//!    header is refused with a warning);
//! 2. vendor `01.0f` (eProsima Fast DDS) → Enhanced;
//! 3. vendor `01.12` (RustDDS, e.g. another ros2-client program): ros2-client's Cyclone-mapping
//!    client sends `related_sample_identity` *and* a header whose first 8 bytes are the last 8
//!    bytes of its request writer's GUID → Cyclone if both hold, Enhanced otherwise (its
//!    Enhanced client sends no `related_sample_identity`; the reply then names the request
//!    writer, which Enhanced clients accept too);
//! 4. any other vendor → Enhanced, logged once per client.
//!
//! The decision is cached per request-writer GUID (a client never changes layout) and logged
//! once per client (debug; info for an unknown vendor). A node therefore serves rclpy on Fast
//! DDS and rclcpp on Cyclone at the same time, on the same endpoints.
//!
//! # Replies that wait for their reader
//! The reply writer is volatile: a reply written before the client's reply reader has matched
//! it is never delivered, and a fast client can send its request before our side has matched
//! its reader (both rmws wait for this too). [`Service::respond`] therefore sends at once only
//! if the reader is known to be matched — Enhanced: exactly the reader named by
//! `related_sample_identity`; Cyclone and readerless identities: any reader of the client's
//! participant (same GUID prefix) on the reply topic. Otherwise the reply is kept and
//! [`Service::poll`] sends it as soon as the reader matches. Matches come from the writer's
//! `PublicationMatched` events; RustDDS keeps only 4 of them between two polls, so a reply
//! still waiting after 50 ms also consults the participant's discovered readers, and one still
//! waiting after 1 s is sent anyway with a warning (lost only if the client really is gone).
//!
//! # Why raw RustDDS entities
//! ros2-client's `Server` fixes one `ServiceMapping` per server, keeps its reader and writer
//! private and cannot set per-sample write options, so it cannot answer both layouts. Here the
//! request reader and reply writer are plain RustDDS no-key entities carrying raw bytes
//! ([`RawAdapter`]); the CDR of the bodies is done here. Exactly one request reader and one
//! reply writer exist per service: Fast DDS's `wait_for_service` requires graph-wide
//! #request-readers == #reply-writers, so a second reader (e.g. a ros2-client `Server` on the
//! same topic) would make it wait forever. The trade-off: raw entities are not listed in the
//! node's `ros_discovery_info`, so `ros2 node info` does not show the services, while
//! `ros2 service list/type/call` and rclpy/rclcpp clients (DDS discovery) find them.

use std::collections::{HashMap, HashSet, VecDeque};
use std::convert::Infallible;
use std::fmt;
use std::marker::PhantomData;
use std::time::{Duration, Instant};

use ros2_client::{MessageTypeName, Name, Node, QosProfile};
use rustdds::bytes::Bytes;
use rustdds::no_key;
use rustdds::rpc::SampleIdentity;
use rustdds::serialization::{deserialize_from_cdr_with_rep_id, to_writer_with_rep_id};
use rustdds::{
    DataWriterStatus, DomainParticipant, GUID, QosPolicies, RepresentationIdentifier as Rep,
    SequenceNumber, StatusEvented, Timestamp, TopicDescription, TopicKind, WriteOptions,
    WriteOptionsBuilder,
};

/// RTPS vendor ids (first two bytes of every GUID prefix).
pub const VENDOR_FAST_DDS: [u8; 2] = [0x01, 0x0f];
pub const VENDOR_CYCLONE: [u8; 2] = [0x01, 0x10];
pub const VENDOR_RUSTDDS: [u8; 2] = [0x01, 0x12];

/// Bytes of the Cyclone request/reply header.
pub const CYCLONE_HEADER_LEN: usize = 16;

/// How long a reply waits for its client's reader to match before it is sent anyway.
const REPLY_WAIT: Duration = Duration::from_secs(1);
/// After this, a waiting reply also looks at discovery (a lost match event).
const DISCOVERY_GRACE: Duration = Duration::from_millis(50);
/// At most one warning per service this often for bad requests (the others are counted).
const WARN_EVERY: Duration = Duration::from_secs(5);
/// Undecodable samples skipped in one `try_receive` before it yields.
const MAX_SKIP: usize = 64;
/// Clients whose layout is remembered; beyond this the ones idle longest are forgotten.
const LAYOUT_CACHE_MAX: usize = 512;

/// The wire layout of one client's requests and replies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Layout {
    /// Fast DDS: body only, identity in `related_sample_identity`.
    Enhanced,
    /// Cyclone DDS: 16-byte header (client id, sequence) before the body, echoed in the reply.
    Cyclone,
}

impl Layout {
    pub fn as_str(self) -> &'static str {
        match self {
            Layout::Enhanced => "enhanced",
            Layout::Cyclone => "cyclone",
        }
    }
}

impl fmt::Display for Layout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The Cyclone header of one request, as received (`guid` is the client's id, `seq` its
/// request number). Reply headers are these two values, little endian.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CycloneHeader {
    pub guid: u64,
    pub seq: i64,
}

impl CycloneHeader {
    /// The header at the start of `value` (the payload after the encapsulation), in the byte
    /// order of `rep`; `None` if `value` is too short.
    pub fn parse(value: &[u8], rep: Rep) -> Option<Self> {
        let g: [u8; 8] = value.get(0..8)?.try_into().ok()?;
        let s: [u8; 8] = value.get(8..16)?.try_into().ok()?;
        Some(if is_big_endian(rep) {
            Self {
                guid: u64::from_be_bytes(g),
                seq: i64::from_be_bytes(s),
            }
        } else {
            Self {
                guid: u64::from_le_bytes(g),
                seq: i64::from_le_bytes(s),
            }
        })
    }

    /// The header as a little-endian (CDR_LE) reply carries it: for a little-endian request
    /// the received 16 bytes, unchanged; for a big-endian one the same two values, swapped.
    pub fn to_le_bytes(self) -> [u8; CYCLONE_HEADER_LEN] {
        let mut b = [0; CYCLONE_HEADER_LEN];
        b[0..8].copy_from_slice(&self.guid.to_le_bytes());
        b[8..16].copy_from_slice(&self.seq.to_le_bytes());
        b
    }
}

fn is_big_endian(rep: Rep) -> bool {
    rep == Rep::CDR_BE || rep == Rep::PL_CDR_BE
}

/// Identity of one received request, enough to answer it later (`Clone`, so a caller may keep
/// it, e.g. an action's get_result answered when the goal ends).
#[derive(Clone, Debug)]
pub struct RequestId {
    layout: Layout,
    /// The request's writer (the client's request writer).
    writer: GUID,
    /// RTPS writer sequence number of the request DATA.
    sn: SequenceNumber,
    /// Enhanced: the GUID the reply's `related_sample_identity` names (the client's reply
    /// reader from Fast DDS, else the request writer).
    reply_to: GUID,
    /// Cyclone: the header, echoed in the reply.
    cyclone: Option<CycloneHeader>,
}

impl RequestId {
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// The number the client matches the reply by: the request's RTPS writerSN (Enhanced) or
    /// the header's sequence (Cyclone).
    pub fn sequence_number(&self) -> i64 {
        match self.cyclone {
            Some(h) => h.seq,
            None => i64::from(self.sn),
        }
    }

    /// The Cyclone header received with the request (Cyclone layout only).
    pub fn cyclone_header(&self) -> Option<CycloneHeader> {
        self.cyclone
    }

    /// The vendor id of the client's DDS implementation.
    pub fn vendor(&self) -> [u8; 2] {
        vendor_of(&self.writer)
    }
}

/// Why a client got its layout (for the once-per-client log line).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Basis {
    CycloneVendor,
    FastDdsVendor,
    /// A RustDDS client with related_sample_identity and a header naming its writer
    /// (ros2-client's Cyclone mapping).
    RustDdsCycloneHeader,
    /// A RustDDS client without such a header (ros2-client's Enhanced mapping).
    RustDdsEnhanced,
    /// Another vendor: Enhanced by default.
    OtherVendor,
}

fn vendor_of(g: &GUID) -> [u8; 2] {
    let b = g.to_bytes();
    [b[0], b[1]]
}

/// Name of a DDS vendor id, for logs.
pub fn vendor_name(v: [u8; 2]) -> &'static str {
    match v {
        [0x01, 0x01] => "RTI Connext DDS",
        [0x01, 0x02] => "OpenSplice",
        VENDOR_FAST_DDS => "Fast DDS",
        VENDOR_CYCLONE => "Cyclone DDS",
        VENDOR_RUSTDDS => "RustDDS",
        _ => "unknown vendor",
    }
}

/// The detection rules of the module doc: `writer` of the request DATA, its
/// `related_sample_identity` and its payload after the encapsulation.
fn detect(writer: &GUID, rsi: Option<&SampleIdentity>, value: &[u8]) -> (Layout, Basis) {
    match vendor_of(writer) {
        VENDOR_CYCLONE => (Layout::Cyclone, Basis::CycloneVendor),
        VENDOR_FAST_DDS => (Layout::Enhanced, Basis::FastDdsVendor),
        VENDOR_RUSTDDS => {
            if rsi.is_some() && value.get(0..8) == Some(&writer.to_bytes()[8..16]) {
                (Layout::Cyclone, Basis::RustDdsCycloneHeader)
            } else {
                (Layout::Enhanced, Basis::RustDdsEnhanced)
            }
        }
        _ => (Layout::Enhanced, Basis::OtherVendor),
    }
}

/// Decodes one request in `layout`: its identity and its body.
fn decode_request<Req: serde::de::DeserializeOwned>(
    layout: Layout,
    writer: GUID,
    sn: SequenceNumber,
    rsi: Option<&SampleIdentity>,
    rep: Rep,
    value: &[u8],
) -> Result<(RequestId, Req), String> {
    let (cyclone, body) = match layout {
        Layout::Enhanced => (None, value),
        Layout::Cyclone => {
            let h = CycloneHeader::parse(value, rep).ok_or_else(|| {
                format!(
                    "Cyclone-layout request of {} bytes, shorter than its {CYCLONE_HEADER_LEN}-byte header",
                    value.len()
                )
            })?;
            (Some(h), &value[CYCLONE_HEADER_LEN..])
        }
    };
    let (req, _) = deserialize_from_cdr_with_rep_id::<Req>(body, rep).map_err(|e| {
        format!(
            "{layout}-layout request body of {} bytes not decodable: {e}",
            body.len()
        )
    })?;
    let reply_to = rsi
        .map(|r| r.writer_guid)
        .filter(|g| *g != GUID::GUID_UNKNOWN)
        .unwrap_or(writer);
    Ok((
        RequestId {
            layout,
            writer,
            sn,
            reply_to,
            cyclone,
        },
        req,
    ))
}

/// The reply's payload (after the encapsulation, which is CDR_LE): the echoed header for
/// Cyclone, then the response's CDR.
fn reply_payload<Resp: serde::Serialize>(id: &RequestId, resp: &Resp) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(64);
    if let Some(h) = id.cyclone {
        out.extend_from_slice(&h.to_le_bytes());
    }
    // The serializer aligns relative to its own start: the body after the 8-aligned header
    // is laid out exactly as it would be alone.
    to_writer_with_rep_id(&mut out, resp, Rep::CDR_LE)
        .map_err(|e| format!("response not serialisable: {e}"))?;
    Ok(out)
}

/// The reply's write options: Enhanced replies name (client reader or request writer, request
/// writerSN) in `related_sample_identity`; Cyclone replies need none (the header says it all).
fn reply_identity(id: &RequestId) -> Option<SampleIdentity> {
    match id.layout {
        Layout::Enhanced => Some(SampleIdentity {
            writer_guid: id.reply_to,
            sequence_number: id.sn,
        }),
        Layout::Cyclone => None,
    }
}

fn reply_options(id: &RequestId) -> WriteOptions {
    let b = WriteOptionsBuilder::new().source_timestamp(Timestamp::now());
    match reply_identity(id) {
        Some(si) => b.related_sample_identity(si),
        None => b,
    }
    .build()
}

/// The reader a reply must wait for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Target {
    /// Exactly this reader (Fast DDS names its reply reader).
    Reader(GUID),
    /// Any reader of this participant (GUID prefix) on the reply topic.
    Participant([u8; 12]),
}

impl Target {
    fn of(id: &RequestId) -> Self {
        if id.layout == Layout::Enhanced && id.reply_to.entity_id.entity_kind.is_reader() {
            Target::Reader(id.reply_to)
        } else {
            Target::Participant(prefix(&id.writer))
        }
    }

    fn is(&self, reader: &GUID) -> bool {
        match self {
            Target::Reader(g) => g == reader,
            Target::Participant(p) => prefix(reader) == *p,
        }
    }
}

fn prefix(g: &GUID) -> [u8; 12] {
    let mut p = [0; 12];
    p.copy_from_slice(&g.to_bytes()[0..12]);
    p
}

/// Readers currently matched by the reply writer, from its PublicationMatched events.
#[derive(Debug, Default)]
struct Matched {
    readers: HashSet<GUID>,
}

impl Matched {
    fn apply(&mut self, status: &DataWriterStatus) {
        if let DataWriterStatus::PublicationMatched {
            current, reader, ..
        } = status
        {
            match current.count_change() {
                c if c > 0 => {
                    self.readers.insert(*reader);
                }
                c if c < 0 => {
                    self.readers.remove(reader);
                }
                _ => {}
            }
        }
    }

    fn has(&self, t: &Target) -> bool {
        self.readers.iter().any(|r| t.is(r))
    }

    fn insert(&mut self, reader: GUID) {
        self.readers.insert(reader);
    }
}

/// `01.0f.ab.cd.…|00.00.01.04`, for logs.
fn guid_hex(g: &GUID) -> String {
    let b = g.to_bytes();
    let hex = |s: &[u8]| {
        s.iter()
            .map(|x| format!("{x:02x}"))
            .collect::<Vec<_>>()
            .join(".")
    };
    format!("{}|{}", hex(&b[0..12]), hex(&b[12..16]))
}

/// One sample's payload as bytes, and its encapsulation.
#[derive(Clone, Debug)]
struct RawSample {
    bytes: Bytes,
    rep: Rep,
}

/// Pass-through (de)serializer adapter: CDR of the bodies is done by [`Service`] itself, since
/// the layout is known only per sample.
struct RawAdapter;

/// The decoder of [`RawAdapter`].
#[derive(Clone)]
struct RawDecoder;

const RAW_ENCODINGS: [Rep; 2] = [Rep::CDR_LE, Rep::CDR_BE];

impl no_key::DeserializerAdapter<RawSample> for RawAdapter {
    type Error = Infallible;
    type Decoded = RawSample;

    fn supported_encodings() -> &'static [Rep] {
        &RAW_ENCODINGS
    }

    fn transform_decoded(decoded: RawSample) -> RawSample {
        decoded
    }
}

impl no_key::DefaultDecoder<RawSample> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

impl<'de> no_key::Decode<'de, RawSample> for RawDecoder {
    type Error = Infallible;

    fn decode_bytes(self, input: &'de [u8], rep: Rep) -> Result<RawSample, Infallible> {
        Ok(RawSample {
            bytes: Bytes::copy_from_slice(input),
            rep,
        })
    }
}

impl no_key::SerializerAdapter<RawSample> for RawAdapter {
    type Error = Infallible;

    fn output_encoding() -> Rep {
        Rep::CDR_LE
    }

    fn to_bytes(value: &RawSample) -> Result<Bytes, Infallible> {
        Ok(value.bytes.clone())
    }
}

/// Warn at most every [`WARN_EVERY`]; the others are counted and reported with the next one.
#[derive(Debug, Default)]
struct Throttle {
    last: Option<Instant>,
    suppressed: u32,
}

impl Throttle {
    fn warn(&mut self, service: &str, msg: &str) {
        if self.last.is_none_or(|t| t.elapsed() >= WARN_EVERY) {
            if self.suppressed > 0 {
                log::warn!(
                    "service {service}: {msg} (and {} more bad requests since the last warning)",
                    self.suppressed
                );
            } else {
                log::warn!("service {service}: {msg}");
            }
            self.last = Some(Instant::now());
            self.suppressed = 0;
        } else {
            self.suppressed += 1;
            log::debug!("service {service}: {msg}");
        }
    }
}

/// A reply waiting for its client's reader.
struct Pending {
    id: RequestId,
    target: Target,
    payload: Bytes,
    since: Instant,
}

/// A service server answering both layouts (see the module doc).
pub struct Service<Req, Resp> {
    name: String,
    reply_topic: String,
    participant: DomainParticipant,
    reader: no_key::SimpleDataReader<RawSample, RawAdapter>,
    writer: no_key::DataWriter<RawSample, RawAdapter>,
    _subscriber: rustdds::Subscriber,
    _publisher: rustdds::Publisher,
    layouts: HashMap<GUID, (Layout, Instant)>,
    matched: Matched,
    pending: VecDeque<Pending>,
    bad: Throttle,
    _types: PhantomData<fn(Req) -> Resp>,
}

/// The node's DDS participant. ros2-client's `Node` does not hand it out, but every topic it
/// creates knows it: this creates a placeholder topic that never gets a reader or writer
/// (RustDDS announces a topic only with its first endpoint), so nothing goes on the wire.
fn participant_of(node: &Node) -> anyhow::Result<DomainParticipant> {
    let name = Name::new("/", "_flow_docking_service_participant")
        .map_err(|e| anyhow::anyhow!("placeholder topic name: {e}"))?;
    let t = node
        .create_topic(
            &name,
            MessageTypeName::new("flow_docking_msgs", "Unused"),
            &super::qos::service(),
        )
        .map_err(|e| anyhow::anyhow!("placeholder topic: {e:?}"))?;
    t.participant()
        .ok_or_else(|| anyhow::anyhow!("the node's DDS participant is gone"))
}

impl<Req: serde::de::DeserializeOwned, Resp: serde::Serialize> Service<Req, Resp> {
    /// `name`: the resolved absolute ROS service name, e.g. "/robot1/flow_docking/start";
    /// `request_type` / `response_type`: the DDS type names, e.g.
    /// "std_srvs::srv::dds_::Trigger_Request_" / "std_srvs::srv::dds_::Trigger_Response_"
    /// (action services use "flow_docking_msgs::action::dds_::Dock_SendGoal_Request_" etc.).
    pub fn new(
        node: &mut Node,
        name: &str,
        request_type: &str,
        response_type: &str,
    ) -> anyhow::Result<Self> {
        let parsed =
            Name::parse(name).map_err(|e| anyhow::anyhow!("service name '{name}': {e}"))?;
        if !parsed.is_absolute() {
            anyhow::bail!("service name '{name}' is not absolute (resolve it first)");
        }
        let participant = participant_of(node)?;
        let qos: QosPolicies = (&super::qos::service()).into();
        let request_topic = format!("rq{name}Request");
        let reply_topic = format!("rr{name}Reply");
        let rq = participant
            .create_topic(
                request_topic.clone(),
                request_type.to_string(),
                &qos,
                TopicKind::NoKey,
            )
            .map_err(|e| anyhow::anyhow!("topic {request_topic}: {e:?}"))?;
        let rr = participant
            .create_topic(
                reply_topic.clone(),
                response_type.to_string(),
                &qos,
                TopicKind::NoKey,
            )
            .map_err(|e| anyhow::anyhow!("topic {reply_topic}: {e:?}"))?;
        let subscriber = participant
            .create_subscriber(&QosPolicies::from(QosProfile::subscription_default()))
            .map_err(|e| anyhow::anyhow!("subscriber for {name}: {e:?}"))?;
        let publisher = participant
            .create_publisher(&QosPolicies::from(QosProfile::publisher_default()))
            .map_err(|e| anyhow::anyhow!("publisher for {name}: {e:?}"))?;
        let reader = subscriber
            .create_simple_datareader_no_key::<RawSample, RawAdapter>(&rq, Some(qos.clone()))
            .map_err(|e| anyhow::anyhow!("request reader {request_topic}: {e:?}"))?;
        let writer = publisher
            .create_datawriter_no_key::<RawSample, RawAdapter>(&rr, Some(qos))
            .map_err(|e| anyhow::anyhow!("reply writer {reply_topic}: {e:?}"))?;
        Ok(Self {
            name: name.to_string(),
            reply_topic,
            participant,
            reader,
            writer,
            _subscriber: subscriber,
            _publisher: publisher,
            layouts: HashMap::new(),
            matched: Matched::default(),
            pending: VecDeque::new(),
            bad: Throttle::default(),
            _types: PhantomData,
        })
    }

    /// Convenience for `pkg/srv/Name` services: type names built as rosidl does.
    pub fn new_srv(node: &mut Node, name: &str, package: &str, srv: &str) -> anyhow::Result<Self> {
        Self::new(
            node,
            name,
            &format!("{package}::srv::dds_::{srv}_Request_"),
            &format!("{package}::srv::dds_::{srv}_Response_"),
        )
    }

    /// The service's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Non-blocking: the next request, decoded; undecodable requests are logged (warn,
    /// throttled) and skipped.
    pub fn try_receive(&mut self) -> Option<(RequestId, Req)> {
        self.drain_status();
        self.reader.drain_read_notifications();
        for _ in 0..MAX_SKIP {
            let dcc = match self.reader.try_take_one() {
                Ok(Some(d)) => d,
                Ok(None) => return None,
                Err(e) => {
                    self.bad
                        .warn(&self.name, &format!("unreadable request: {e:?}"));
                    continue;
                }
            };
            let rsi = dcc.related_sample_identity();
            let writer = dcc.writer_guid;
            let RawSample { bytes, rep } = &dcc.sample;
            let layout = self.layout_of(&writer, rsi.as_ref(), bytes);
            match decode_request::<Req>(
                layout,
                writer,
                dcc.sequence_number,
                rsi.as_ref(),
                *rep,
                bytes,
            ) {
                Ok(r) => return Some(r),
                Err(e) => {
                    let msg = format!(
                        "request from {} ({}) skipped: {e}",
                        guid_hex(&writer),
                        vendor_name(vendor_of(&writer))
                    );
                    self.bad.warn(&self.name, &msg);
                }
            }
        }
        None
    }

    /// Answers in the request's own layout. If the client's reply reader is not matched yet,
    /// the reply is kept and sent by [`Self::poll`] (sent anyway with a warning after ~1 s).
    pub fn respond(&mut self, id: RequestId, resp: Resp) {
        let payload = match reply_payload(&id, &resp) {
            Ok(p) => p,
            Err(e) => {
                log::warn!("service {}: reply dropped: {e}", self.name);
                return;
            }
        };
        self.pending.push_back(Pending {
            target: Target::of(&id),
            id,
            payload: Bytes::from(payload),
            since: Instant::now(),
        });
        self.poll();
    }

    /// Sends replies waiting for their reader to match; call every tick.
    pub fn poll(&mut self) {
        self.drain_status();
        if self.pending.is_empty() {
            return;
        }
        let mut discovered: Option<Vec<GUID>> = None;
        let mut keep = VecDeque::new();
        for p in std::mem::take(&mut self.pending) {
            let age = p.since.elapsed();
            if self.matched.has(&p.target) {
                self.send(p);
                continue;
            }
            if age >= DISCOVERY_GRACE {
                let d = discovered.get_or_insert_with(|| self.discovered_reply_readers());
                if let Some(r) = d.iter().find(|r| p.target.is(r)) {
                    // Its match event was lost (RustDDS keeps 4 between polls).
                    log::debug!(
                        "service {}: reader {} known from discovery only",
                        self.name,
                        guid_hex(r)
                    );
                    self.matched.insert(*r);
                    self.send(p);
                    continue;
                }
            }
            if age >= REPLY_WAIT {
                log::warn!(
                    "service {}: the reply reader of client {} ({}) has not matched within {:.1} s; reply sent anyway (lost if the client is gone)",
                    self.name,
                    guid_hex(&p.id.writer),
                    vendor_name(p.id.vendor()),
                    age.as_secs_f64()
                );
                self.send(p);
                continue;
            }
            keep.push_back(p);
        }
        self.pending = keep;
    }

    fn send(&self, p: Pending) {
        let opts = reply_options(&p.id);
        let sample = RawSample {
            bytes: p.payload,
            rep: Rep::CDR_LE,
        };
        if let Err(e) = self.writer.write_with_options(sample, opts) {
            log::warn!(
                "service {}: reply to {} not sent: {e:?}",
                self.name,
                guid_hex(&p.id.writer)
            );
        }
    }

    fn drain_status(&mut self) {
        // Bounded: the channel holds at most 4 events.
        for _ in 0..64 {
            match self.writer.try_recv_status() {
                Some(s) => self.matched.apply(&s),
                None => break,
            }
        }
    }

    /// Remote readers on the reply topic known to discovery.
    fn discovered_reply_readers(&self) -> Vec<GUID> {
        self.participant
            .discovered_readers()
            .into_iter()
            .filter(|d| *d.subscription_topic_data.topic_name() == self.reply_topic)
            .map(|d| d.reader_proxy.remote_reader_guid)
            .collect()
    }

    /// The layout of `writer`'s requests: cached, else detected (and logged once).
    fn layout_of(&mut self, writer: &GUID, rsi: Option<&SampleIdentity>, value: &[u8]) -> Layout {
        let now = Instant::now();
        if let Some((l, used)) = self.layouts.get_mut(writer) {
            *used = now;
            return *l;
        }
        let (layout, basis) = detect(writer, rsi, value);
        let vendor = vendor_of(writer);
        let line = format!(
            "service {}: client {} ({}, vendor {:02x}.{:02x}) uses the {layout} layout ({basis:?}{})",
            self.name,
            guid_hex(writer),
            vendor_name(vendor),
            vendor[0],
            vendor[1],
            rsi.map(|r| format!(", related_sample_identity {}", guid_hex(&r.writer_guid)))
                .unwrap_or_default()
        );
        if basis == Basis::OtherVendor {
            log::info!("{line}; replying Fast DDS-style by default");
        } else {
            log::debug!("{line}");
        }
        if self.layouts.len() >= LAYOUT_CACHE_MAX {
            // Clients of finished `ros2 param` calls: forget those idle longest.
            let mut ages: Vec<Instant> = self.layouts.values().map(|(_, t)| *t).collect();
            ages.sort_unstable();
            let cut = ages[ages.len() / 2];
            self.layouts.retain(|_, (_, t)| *t > cut);
        }
        self.layouts.insert(*writer, (layout, now));
        layout
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rustdds::dds::statusevents::CountWithChange;

    fn guid(bytes: [u8; 16]) -> GUID {
        GUID::from_bytes(bytes)
    }

    /// A Fast DDS request writer and its reply reader (same participant).
    fn fast_dds() -> (GUID, GUID) {
        let p = [
            0x01, 0x0f, 0x44, 0x2a, 0x10, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00,
        ];
        let mut w = [0; 16];
        w[..12].copy_from_slice(&p);
        w[12..].copy_from_slice(&[0x00, 0x00, 0x12, 0x03]);
        let mut r = w;
        r[12..].copy_from_slice(&[0x00, 0x00, 0x13, 0x04]);
        (guid(w), guid(r))
    }

    fn cyclone_writer() -> GUID {
        guid([
            0x01, 0x10, 0x9a, 0x3c, 0x55, 0x1e, 0x07, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
            0x01, 0x03,
        ])
    }

    fn rustdds_writer() -> GUID {
        guid([
            0x01, 0x12, 0xaa, 0xbb, 0xcc, 0xdd, 0xee, 0xff, 0x11, 0x22, 0x33, 0x44, 0x00, 0x00,
            0x07, 0x03,
        ])
    }

    fn cdr<T: serde::Serialize>(v: &T) -> Vec<u8> {
        let mut out = Vec::new();
        to_writer_with_rep_id(&mut out, v, Rep::CDR_LE).unwrap();
        out
    }

    #[derive(Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct Names {
        names: Vec<String>,
    }

    #[test]
    fn cyclone_header_little_endian_is_echoed_byte_for_byte() {
        let raw: [u8; 16] = [
            0xde, 0xad, 0xbe, 0xef, 0x01, 0x02, 0x03, 0x84, 0x05, 0, 0, 0, 0, 0, 0, 0x80,
        ];
        let h = CycloneHeader::parse(&raw, Rep::CDR_LE).unwrap();
        assert_eq!(h.guid, 0x8403_0201_efbe_adde);
        assert_eq!(h.seq, i64::from_le_bytes(raw[8..16].try_into().unwrap()));
        assert!(h.seq < 0, "any 64-bit pattern, sign bit included");
        assert_eq!(h.to_le_bytes(), raw);
        assert!(CycloneHeader::parse(&raw[..15], Rep::CDR_LE).is_none());
    }

    #[test]
    fn cyclone_header_big_endian_is_answered_little_endian() {
        let mut raw = [0u8; 16];
        raw[0..8].copy_from_slice(&0x0102_0304_0506_0708u64.to_be_bytes());
        raw[8..16].copy_from_slice(&5i64.to_be_bytes());
        let h = CycloneHeader::parse(&raw, Rep::CDR_BE).unwrap();
        assert_eq!(
            h,
            CycloneHeader {
                guid: 0x0102_0304_0506_0708,
                seq: 5
            }
        );
        let le = h.to_le_bytes();
        assert_eq!(&le[0..8], &0x0102_0304_0506_0708u64.to_le_bytes());
        assert_eq!(&le[8..16], &[5, 0, 0, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn detection_rules() {
        let (fw, fr) = fast_dds();
        let fast_rsi = SampleIdentity {
            writer_guid: fr,
            sequence_number: SequenceNumber::UNKNOWN,
        };
        assert_eq!(
            detect(&fw, Some(&fast_rsi), &[1]),
            (Layout::Enhanced, Basis::FastDdsVendor)
        );
        // Cyclone: by vendor alone (no inline QoS at all).
        let body = [0u8; 20];
        assert_eq!(
            detect(&cyclone_writer(), None, &body),
            (Layout::Cyclone, Basis::CycloneVendor)
        );
        // RustDDS: ros2-client's Cyclone client (rsi + header = writer GUID tail) ...
        let w = rustdds_writer();
        let mut hdr = w.to_bytes()[8..16].to_vec();
        hdr.extend([0, 0, 0, 1, 0, 0, 0, 0, 1]);
        let own_rsi = SampleIdentity {
            writer_guid: w,
            sequence_number: SequenceNumber::from(1),
        };
        assert_eq!(
            detect(&w, Some(&own_rsi), &hdr),
            (Layout::Cyclone, Basis::RustDdsCycloneHeader)
        );
        // ... its Enhanced client (no rsi), and rsi without the header.
        assert_eq!(
            detect(&w, None, &hdr),
            (Layout::Enhanced, Basis::RustDdsEnhanced)
        );
        assert_eq!(
            detect(&w, Some(&own_rsi), &[0u8; 20]),
            (Layout::Enhanced, Basis::RustDdsEnhanced)
        );
        assert_eq!(
            detect(&w, Some(&own_rsi), &hdr[..5]),
            (Layout::Enhanced, Basis::RustDdsEnhanced)
        );
        // Another vendor: Enhanced by default.
        let mut rti = fw.to_bytes();
        rti[1] = 0x01;
        assert_eq!(
            detect(&guid(rti), None, &[1]),
            (Layout::Enhanced, Basis::OtherVendor)
        );
    }

    #[test]
    fn fast_dds_request_is_answered_to_its_reader_with_the_request_writer_sn() {
        let (fw, fr) = fast_dds();
        let rsi = SampleIdentity {
            writer_guid: fr,
            sequence_number: SequenceNumber::UNKNOWN,
        };
        let req = Names {
            names: vec!["gain".into()],
        };
        let (id, got) = decode_request::<Names>(
            Layout::Enhanced,
            fw,
            SequenceNumber::from(7),
            Some(&rsi),
            Rep::CDR_LE,
            &cdr(&req),
        )
        .unwrap();
        assert_eq!(got, req);
        assert_eq!(id.sequence_number(), 7);
        let si = reply_identity(&id).unwrap();
        assert_eq!(si.writer_guid, fr, "the client's reply reader");
        assert_eq!(
            si.sequence_number,
            SequenceNumber::from(7),
            "writerSN, not UNKNOWN"
        );
        assert_eq!(Target::of(&id), Target::Reader(fr));
        // Body only.
        assert_eq!(reply_payload(&id, &req).unwrap(), cdr(&req));

        // Without rsi (ros2-client's Enhanced client): the reply names the request writer and
        // waits for any reader of that participant.
        let w = rustdds_writer();
        let (id, _) = decode_request::<Names>(
            Layout::Enhanced,
            w,
            SequenceNumber::from(3),
            None,
            Rep::CDR_LE,
            &cdr(&req),
        )
        .unwrap();
        assert_eq!(reply_identity(&id).unwrap().writer_guid, w);
        let t = Target::of(&id);
        assert_eq!(t, Target::Participant(prefix(&w)));
        let mut reader = w.to_bytes();
        reader[15] = 0x04;
        assert!(t.is(&guid(reader)));
        assert!(!t.is(&fast_dds().1));
    }

    #[test]
    fn cyclone_request_is_answered_with_its_header_and_the_body_after_it() {
        let req = Names {
            names: vec!["gain".into(), "x".into()],
        };
        let mut payload = vec![0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77, 0x88];
        payload.extend(42i64.to_le_bytes());
        payload.extend(cdr(&req));
        let (id, got) = decode_request::<Names>(
            Layout::Cyclone,
            cyclone_writer(),
            SequenceNumber::from(1),
            None,
            Rep::CDR_LE,
            &payload,
        )
        .unwrap();
        assert_eq!(got, req);
        assert_eq!(
            id.sequence_number(),
            42,
            "the header's seq, not the writerSN"
        );
        assert_eq!(reply_identity(&id), None);
        assert_eq!(
            Target::of(&id),
            Target::Participant(prefix(&cyclone_writer()))
        );
        // Reply: the same 16 bytes, then the response (alignment from the body's start: a
        // u64 after a 1-byte bool sits at body offset 8).
        #[derive(serde::Serialize)]
        struct R {
            ok: bool,
            n: u64,
        }
        let reply = reply_payload(&id, &R { ok: true, n: 9 }).unwrap();
        assert_eq!(&reply[..16], &payload[..16]);
        let mut body = vec![1, 0, 0, 0, 0, 0, 0, 0];
        body.extend(9u64.to_le_bytes());
        assert_eq!(&reply[16..], &body[..]);

        // Too short, or a body that does not decode: an error, never a panic.
        for bad in [&payload[..10], &payload[..18]] {
            let e = decode_request::<Names>(
                Layout::Cyclone,
                cyclone_writer(),
                SequenceNumber::from(2),
                None,
                Rep::CDR_LE,
                bad,
            )
            .unwrap_err();
            assert!(e.contains("header") || e.contains("not decodable"), "{e}");
        }
    }

    #[test]
    fn big_endian_cyclone_request_is_decoded_in_its_byte_order() {
        let mut payload = Vec::new();
        payload.extend(0xabcdu64.to_be_bytes());
        payload.extend(3i64.to_be_bytes());
        payload.extend(1u32.to_be_bytes()); // one name
        payload.extend(5u32.to_be_bytes());
        payload.extend(b"gain\0");
        let (id, got) = decode_request::<Names>(
            Layout::Cyclone,
            cyclone_writer(),
            SequenceNumber::from(1),
            None,
            Rep::CDR_BE,
            &payload,
        )
        .unwrap();
        assert_eq!(got.names, vec!["gain"]);
        let h = id.cyclone_header().unwrap();
        assert_eq!((h.guid, h.seq), (0xabcd, 3));
        let reply = reply_payload(&id, &1u8).unwrap();
        assert_eq!(&reply[..8], &0xabcdu64.to_le_bytes());
        assert_eq!(&reply[8..16], &3i64.to_le_bytes());
        assert_eq!(reply[16], 1);
    }

    #[test]
    fn matched_readers_follow_publication_matched_events() {
        let (fw, fr) = fast_dds();
        let mut m = Matched::default();
        let t = Target::Reader(fr);
        assert!(!m.has(&t));
        let ev = |change: i32, reader: GUID| DataWriterStatus::PublicationMatched {
            total: CountWithChange::start_from(1, change.max(0)),
            current: CountWithChange::start_from(change.max(0), change),
            reader,
        };
        m.apply(&ev(1, fr));
        assert!(m.has(&t));
        assert!(m.has(&Target::Participant(prefix(&fw))), "same participant");
        assert!(!m.has(&Target::Participant(prefix(&cyclone_writer()))));
        m.apply(&ev(-1, fr));
        assert!(!m.has(&t));
    }

    #[test]
    fn guid_hex_shows_the_vendor_first() {
        let (_, r) = fast_dds();
        assert!(guid_hex(&r).starts_with("01.0f."), "{}", guid_hex(&r));
        assert!(guid_hex(&r).ends_with("|00.00.13.04"));
        assert_eq!(vendor_name(vendor_of(&cyclone_writer())), "Cyclone DDS");
    }
}
