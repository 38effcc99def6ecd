#!/usr/bin/env python3
"""The `~/dock` action and the lifecycle services of `flow_docking run` called the way
rmw_cyclonedds_cpp calls them, on Eclipse Cyclone DDS (PyPI cyclonedds), for tests/ros_services.rs:

    python tests/peers/cyclone_action_lifecycle.py action    --domain N --fqn /flow_docking [--loopback]
    python tests/peers/cyclone_action_lifecycle.py lifecycle --domain N --fqn /robot1/flow_docking [--loopback]

Services as in cyclone_services.py (whose Client this uses): ROS 2 topic and type names, XCDR1,
the 16-byte Cyclone header `uint64 guid; int64 seq` before the body, one process-wide seq
counter, one client id per service; a client keeps only the replies with its own id. Topics
are subscribed with the QoS rcl uses. Every call is sent once, after all endpoints have matched.
Calls may overlap (a get_result waits for its goal's end while other calls are made), so
replies are filed by seq as they arrive; a reply with our id and a seq we never sent is kept
as a stray.

action (a node whose robot is moving toward a wall): get_result for an unknown goal id;
  goal A (default goal, all zeros) + its get_result at once, as rclpy does; when A's feedback
  shows the robot moving, cancel_goal(A, stamp 0), then cancel_goal(A) again (terminated);
  goal B + its get_result, answered when B ends (docked); get_result(B) again (from the
  node's result cache). Feedback (`Dock_FeedbackMessage_`, reliable, volatile) and status
  (`GoalStatusArray_`, reliable, transient local) are recorded as they arrive.
lifecycle (a node started with lifecycle:=true): get_state, get_available_transitions,
  get_available_states, get_transition_graph, change_state configure, get_state,
  change_state deactivate (refused from inactive), get_state, change_state "activate" (by
  label), get_state, get_available_transitions, deactivate, cleanup, get_state, shutdown,
  get_state, get_available_transitions; ~/transition_event recorded.

Prints one JSON object (calls with headers and decoded replies, every reply heard, topic
samples, matched endpoints; floats that are not finite as strings) for the Rust test to check.
"""

import argparse
import json
import math
import random
import sys
import time
from dataclasses import dataclass, fields, is_dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int8, int32, int64, sequence, uint8, uint16, uint32, uint64
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

import cyclone_services as cs

# ---- builtin_interfaces, unique_identifier_msgs, action_msgs (Jazzy), fields in .msg order ----


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Duration(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: int32
    nanosec: uint32


@dataclass
class UUID(IdlStruct, typename="unique_identifier_msgs::msg::dds_::UUID_"):
    uuid: array[uint8, 16]


@dataclass
class GoalInfo(IdlStruct, typename="action_msgs::msg::dds_::GoalInfo_"):
    goal_id: UUID
    stamp: Time


@dataclass
class GoalStatus(IdlStruct, typename="action_msgs::msg::dds_::GoalStatus_"):
    goal_info: GoalInfo
    status: int8


@dataclass
class GoalStatusArray(IdlStruct, typename="action_msgs::msg::dds_::GoalStatusArray_"):
    status_list: sequence[GoalStatus]


@dataclass
class CancelGoalReq(IdlStruct, typename="action_msgs::srv::dds_::CancelGoal_Request_"):
    guid: uint64
    seq: int64
    goal_info: GoalInfo


@dataclass
class CancelGoalResp(IdlStruct, typename="action_msgs::srv::dds_::CancelGoal_Response_"):
    guid: uint64
    seq: int64
    return_code: int8
    goals_canceling: sequence[GoalInfo]


# ---- flow_docking_msgs/action/Dock (msgs/action/Dock.action) ----


def dock(part):
    return f"flow_docking_msgs::action::dds_::Dock_{part}_"


@dataclass
class DockGoal(IdlStruct, typename=dock("Goal")):
    standoff_distance: float64
    divergence_ref: float64
    max_speed: float64


@dataclass
class DockResult(IdlStruct, typename=dock("Result")):
    success: bool
    error_code: uint16
    standoff_estimate: float64
    reason: str


@dataclass
class DockFeedback(IdlStruct, typename=dock("Feedback")):
    state: str
    reason: str
    tau: float64
    distance: float64
    speed: float64
    elapsed: Duration


@dataclass
class DockFeedbackMessage(IdlStruct, typename=dock("FeedbackMessage")):
    goal_id: UUID
    feedback: DockFeedback


@dataclass
class SendGoalReq(IdlStruct, typename=dock("SendGoal_Request")):
    guid: uint64
    seq: int64
    goal_id: UUID
    goal: DockGoal


@dataclass
class SendGoalResp(IdlStruct, typename=dock("SendGoal_Response")):
    guid: uint64
    seq: int64
    accepted: bool
    stamp: Time


@dataclass
class GetResultReq(IdlStruct, typename=dock("GetResult_Request")):
    guid: uint64
    seq: int64
    goal_id: UUID


@dataclass
class GetResultResp(IdlStruct, typename=dock("GetResult_Response")):
    guid: uint64
    seq: int64
    status: int8
    result: DockResult


# ---- lifecycle_msgs (Jazzy) ----


def lc(kind, name):
    return f"lifecycle_msgs::{kind}::dds_::{name}_"


@dataclass
class State(IdlStruct, typename=lc("msg", "State")):
    id: uint8
    label: str


@dataclass
class Transition(IdlStruct, typename=lc("msg", "Transition")):
    id: uint8
    label: str


@dataclass
class TransitionDescription(IdlStruct, typename=lc("msg", "TransitionDescription")):
    transition: Transition
    start_state: State
    goal_state: State


@dataclass
class TransitionEvent(IdlStruct, typename=lc("msg", "TransitionEvent")):
    timestamp: uint64
    transition: Transition
    start_state: State
    goal_state: State


@dataclass
class ChangeStateReq(IdlStruct, typename=lc("srv", "ChangeState_Request")):
    guid: uint64
    seq: int64
    transition: Transition


@dataclass
class ChangeStateResp(IdlStruct, typename=lc("srv", "ChangeState_Response")):
    guid: uint64
    seq: int64
    success: bool


@dataclass
class GetStateReq(IdlStruct, typename=lc("srv", "GetState_Request")):
    guid: uint64
    seq: int64
    structure_needs_at_least_one_member: uint8


@dataclass
class GetStateResp(IdlStruct, typename=lc("srv", "GetState_Response")):
    guid: uint64
    seq: int64
    current_state: State


@dataclass
class GetAvailableStatesReq(IdlStruct, typename=lc("srv", "GetAvailableStates_Request")):
    guid: uint64
    seq: int64
    structure_needs_at_least_one_member: uint8


@dataclass
class GetAvailableStatesResp(IdlStruct, typename=lc("srv", "GetAvailableStates_Response")):
    guid: uint64
    seq: int64
    available_states: sequence[State]


@dataclass
class GetAvailableTransitionsReq(IdlStruct, typename=lc("srv", "GetAvailableTransitions_Request")):
    guid: uint64
    seq: int64
    structure_needs_at_least_one_member: uint8


@dataclass
class GetAvailableTransitionsResp(IdlStruct, typename=lc("srv", "GetAvailableTransitions_Response")):
    guid: uint64
    seq: int64
    available_transitions: sequence[TransitionDescription]


ACTION_SERVICES = {
    "send_goal": (SendGoalReq, SendGoalResp),
    "cancel_goal": (CancelGoalReq, CancelGoalResp),
    "get_result": (GetResultReq, GetResultResp),
}
LIFECYCLE_SERVICES = {
    "get_state": (GetStateReq, GetStateResp),
    "change_state": (ChangeStateReq, ChangeStateResp),
    "get_available_states": (GetAvailableStatesReq, GetAvailableStatesResp),
    "get_available_transitions": (GetAvailableTransitionsReq, GetAvailableTransitionsResp),
    # rcl_lifecycle serves the graph with the GetAvailableTransitions type.
    "get_transition_graph": (GetAvailableTransitionsReq, GetAvailableTransitionsResp),
}


def plain(x):
    """A decoded sample as JSON values: byte arrays in hex, non-finite floats as strings."""
    if is_dataclass(x):
        return {f.name: plain(getattr(x, f.name)) for f in fields(x)}
    if isinstance(x, (bytes, bytearray)):
        return bytes(x).hex()
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return x


class Caller(cs.Client):
    """A client whose calls may overlap: `send` returns the call's record, `pump` files every
    reply heard by its header (ours: by seq; not ours: only in `heard`)."""

    def __init__(self, peer, service, path, types, client_id):
        super().__init__(peer.dp, cs.service_qos(), peer.fqn, path, client_id, types)
        self.name = service
        self.peer = peer
        self.strays = []

    def send(self, what, **body):
        seq = next(cs.SEQ)
        rec = {"service": self.name, "what": what, "guid": self.id, "seq": seq,
               "t_sent": self.peer.now(), "t_reply": None, "ms": None,
               "reply": None, "reply_header": None, "mine": []}
        self.peer.calls.append(rec)
        self.w.write(self.req_t(guid=self.id, seq=seq, **body))
        return rec

    def pump(self):
        for s in self.drain():
            if s.guid != self.id:  # rmw_cyclonedds: another client's reply
                continue
            rec = next((c for c in self.peer.calls if c["service"] == self.name and c["seq"] == s.seq), None)
            if rec is None:
                self.strays.append([s.guid, s.seq])
                continue
            rec["mine"].append([s.guid, s.seq])
            if rec["reply"] is None:
                rec["t_reply"] = self.peer.now()
                rec["ms"] = (rec["t_reply"] - rec["t_sent"]) * 1e3
                rec["reply_header"] = [s.guid, s.seq]
                rec["reply"] = {f.name: plain(getattr(s, f.name)) for f in fields(s) if f.name not in ("guid", "seq")}


class Peer:
    def __init__(self, dp, fqn):
        self.dp, self.fqn = dp, fqn
        self.t0 = time.monotonic()
        self.clients = {}
        self.readers = {}  # name -> DataReader
        self.samples = {}  # name -> [{"t": s, ...decoded}]
        self.undecodable = {}
        self.calls = []
        self.ids = iter(cs.client_ids(random.Random(), 16))

    def now(self):
        return time.monotonic() - self.t0

    def client(self, service, path, types):
        c = Caller(self, service, path, types, next(self.ids))
        self.clients[service] = c
        return c

    def subscribe(self, name, path, type_, qos):
        self.readers[name] = DataReader(self.dp, Topic(self.dp, f"rt{self.fqn}/{path}", type_, qos=qos), qos=qos)
        self.samples[name] = []
        self.undecodable[name] = 0

    def matched(self):
        return (all(c.matched() for c in self.clients.values())
                and all(r.get_matched_publications() for r in self.readers.values()))

    def pump(self):
        for c in self.clients.values():
            c.pump()
        for name, r in self.readers.items():
            for _ in range(64):
                try:
                    got = r.take(N=16)
                except Exception:  # noqa: BLE001 (a sample that does not decode is counted)
                    self.undecodable[name] += 1
                    continue
                if not got:
                    break
                for s in got:
                    self.samples[name].append({"t": self.now(), **plain(s)})

    def wait(self, cond, timeout):
        end = time.monotonic() + timeout
        while True:
            self.pump()
            if cond():
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.002)

    def call(self, service, what, timeout=10.0, **body):
        rec = self.clients[service].send(what, **body)
        self.wait(lambda: rec["reply"] is not None, timeout)
        return rec

    def endpoints(self):
        out = {n: c.endpoints() for n, c in self.clients.items()}
        for n, r in self.readers.items():
            out[n] = {"writers": [cs.guid_hex(d.key) for d in map(r.get_matched_publication_data,
                                                                    r.get_matched_publications()) if d]}
        return out

    def report(self, **extra):
        time.sleep(0.3)  # a duplicate or late reply would arrive here
        self.pump()
        return {
            "participant": cs.guid_hex(self.dp.guid) if hasattr(self.dp, "guid") else None,
            "calls": self.calls,
            "ids": {n: c.id for n, c in self.clients.items()},
            "heard": {n: c.heard for n, c in self.clients.items()},
            "strays": {n: c.strays for n, c in self.clients.items()},
            "endpoints": self.endpoints(),
            "topics": self.samples,
            "undecodable": self.undecodable,
            **extra,
        }


def topic_qos(durability, depth):
    return Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(depth),
               durability, Policy.DataRepresentation(use_cdrv0_representation=True))


def zero_goal():
    return DockGoal(standoff_distance=0.0, divergence_ref=0.0, max_speed=0.0)


def run_action(peer, a):
    for s, types in ACTION_SERVICES.items():
        peer.client(s, f"dock/_action/{s}", types)
    # rcl_action: feedback as rmw_qos_profile_default, status reliable + transient local (keep
    # last 1 on rcl's side; a deeper reader history matches the same and misses nothing).
    peer.subscribe("feedback", "dock/_action/feedback", DockFeedbackMessage, topic_qos(Policy.Durability.Volatile, 100))
    peer.subscribe("status", "dock/_action/status", GoalStatusArray, topic_qos(Policy.Durability.TransientLocal, 10))
    if not peer.wait(peer.matched, a.match_timeout):
        return peer.report(error=f"not matched within {a.match_timeout} s: {peer.endpoints()}")
    rng = random.Random()
    unknown, ga, gb = (UUID(uuid=rng.randbytes(16)) for _ in range(3))
    ids = {"unknown": unknown.uuid.hex(), "a": ga.uuid.hex(), "b": gb.uuid.hex()}
    no_stamp = Time(sec=0, nanosec=0)

    def fail(why):
        return peer.report(goal_ids=ids, error=why)

    peer.call("get_result", "result_unknown", goal_id=unknown)
    # Goal A: cancelled once it moves.
    acc = peer.call("send_goal", "goal_a", goal_id=ga, goal=zero_goal())
    if not (acc["reply"] and acc["reply"]["accepted"]):
        return fail(f"goal A not accepted: {acc}")
    res_a = peer.clients["get_result"].send("result_a", goal_id=ga)

    def moving(gid):
        return any(f["goal_id"]["uuid"] == gid and isinstance(f["feedback"]["speed"], float)
                   and f["feedback"]["speed"] > 0.05 for f in peer.samples["feedback"])

    if not peer.wait(lambda: moving(ids["a"]), a.move_timeout):
        return fail(f"goal A: no feedback with speed > 0.05 m/s within {a.move_timeout} s")
    if res_a["reply"] is not None:
        return fail(f"goal A's get_result answered before the cancel: {res_a}")
    peer.call("cancel_goal", "cancel_a", goal_info=GoalInfo(goal_id=ga, stamp=no_stamp))
    peer.wait(lambda: res_a["reply"] is not None, 10.0)
    peer.call("cancel_goal", "cancel_a_again", goal_info=GoalInfo(goal_id=ga, stamp=no_stamp))
    # Goal B: docks.
    acc = peer.call("send_goal", "goal_b", goal_id=gb, goal=zero_goal())
    if not (acc["reply"] and acc["reply"]["accepted"]):
        return fail(f"goal B not accepted: {acc}")
    res_b = peer.clients["get_result"].send("result_b", goal_id=gb)
    if not peer.wait(lambda: res_b["reply"] is not None, a.dock_timeout):
        return fail(f"goal B: no result within {a.dock_timeout} s")
    peer.call("get_result", "result_b_again", goal_id=gb)
    return peer.report(goal_ids=ids)


def run_lifecycle(peer, a):
    for s, types in LIFECYCLE_SERVICES.items():
        peer.client(s, s, types)
    # rcl_lifecycle publishes ~/transition_event with rmw_qos_profile_default.
    peer.subscribe("transition_event", "transition_event", TransitionEvent, topic_qos(Policy.Durability.Volatile, 100))
    if not peer.wait(peer.matched, a.match_timeout):
        return peer.report(error=f"not matched within {a.match_timeout} s: {peer.endpoints()}")

    def query(service, what):
        return peer.call(service, what, structure_needs_at_least_one_member=0)

    def change(what, tid, label=""):
        return peer.call("change_state", what, transition=Transition(id=tid, label=label))

    query("get_state", "state_initial")
    query("get_available_transitions", "transitions_unconfigured")
    query("get_available_states", "states")
    query("get_transition_graph", "graph")
    change("configure", 1)
    query("get_state", "state_configured")
    change("deactivate_refused", 4)
    query("get_state", "state_after_refusal")
    change("activate_by_label", 0, "activate")
    query("get_state", "state_active")
    query("get_available_transitions", "transitions_active")
    change("deactivate", 4)
    change("cleanup", 2)
    query("get_state", "state_cleaned_up")
    change("shutdown", 5)
    query("get_state", "state_final")
    query("get_available_transitions", "transitions_finalized")
    peer.wait(lambda: len(peer.samples["transition_event"]) >= 10, 3.0)
    return peer.report()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["action", "lifecycle"])
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--fqn", required=True, help="the node's fully qualified name, e.g. /flow_docking")
    ap.add_argument("--loopback", action="store_true", help="configure Cyclone for 127.0.0.1 only")
    ap.add_argument("--match-timeout", type=float, default=20.0)
    ap.add_argument("--move-timeout", type=float, default=20.0, help="action: goal A moving within")
    ap.add_argument("--dock-timeout", type=float, default=60.0, help="action: goal B's result within")
    a = ap.parse_args()
    dom, dp = cs.open_participant(a.domain, a.loopback)  # noqa: F841 (dom keeps the configured domain alive)
    peer = Peer(dp, a.fqn)
    try:
        rep = (run_action if a.mode == "action" else run_lifecycle)(peer, a)
    except Exception as e:  # noqa: BLE001 (reported to the Rust test, with what was recorded)
        rep = peer.report(error=f"{type(e).__name__}: {e}")
    json.dump(rep, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
