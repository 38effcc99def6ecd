#!/usr/bin/env python3
"""A ROS 2 service client the way rmw_cyclonedds_cpp is one, on Eclipse Cyclone DDS (PyPI
cyclonedds), for tests/ros_services.rs: it calls every service of `flow_docking run`.

Requests use the ROS 2 topic and type names (rq/<service>Request, <pkg>::srv::dds_::<Srv>_Request_),
XCDR1 and Cyclone's request layout: a 16-byte header `uint64 guid; int64 seq` (here two IDL
members before the body, which is where rmw_cyclonedds serialises them), then the request.
`guid` is this client's id (rmw_cyclonedds: the request writer's instance handle), `seq` a
process-wide counter starting at 1. Like rmw_cyclonedds, a client keeps only the replies whose
header guid is its own and matches them by seq; every reply heard on a reply topic is recorded,
including other clients' (their first 16 bytes read as a header) and undecodable ones.

Each call is sent once, after the client's writer and reader have matched the node's endpoints
(so a reply lost by the server is a failure, not a retry). Calls, against <fqn>:
  list_parameters, get_parameter_types, describe_parameters, get_parameters,
  set_parameters (a good value, then a bad one), get_parameters (the good value visible),
  set_parameters_atomically (two good values; then one good + one read-only: all refused),
  get_parameters (the atomic values visible, the refused one not), start, stop; then, with
  --soak S, get_parameters again and again for S seconds (overlapping another client's calls).
Prints one JSON object (the calls with their request header, the replies and the matched
endpoints' GUIDs) for the Rust test to check.
"""

import argparse
import itertools
import json
import random
import sys
import time
from dataclasses import asdict, dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int64, sequence, uint8, uint64
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

# rcl_interfaces/msg (Jazzy), fields in .msg order.


@dataclass
class ParameterValue(IdlStruct, typename="rcl_interfaces::msg::dds_::ParameterValue_"):
    type: uint8
    bool_value: bool
    integer_value: int64
    double_value: float64
    string_value: str
    byte_array_value: sequence[uint8]
    bool_array_value: sequence[bool]
    integer_array_value: sequence[int64]
    double_array_value: sequence[float64]
    string_array_value: sequence[str]


@dataclass
class Parameter(IdlStruct, typename="rcl_interfaces::msg::dds_::Parameter_"):
    name: str
    value: ParameterValue


@dataclass
class FloatingPointRange(IdlStruct, typename="rcl_interfaces::msg::dds_::FloatingPointRange_"):
    from_value: float64
    to_value: float64
    step: float64


@dataclass
class IntegerRange(IdlStruct, typename="rcl_interfaces::msg::dds_::IntegerRange_"):
    from_value: int64
    to_value: int64
    step: uint64


@dataclass
class ParameterDescriptor(IdlStruct, typename="rcl_interfaces::msg::dds_::ParameterDescriptor_"):
    name: str
    type: uint8
    description: str
    additional_constraints: str
    read_only: bool
    dynamic_typing: bool
    floating_point_range: sequence[FloatingPointRange]
    integer_range: sequence[IntegerRange]


@dataclass
class SetParametersResult(IdlStruct, typename="rcl_interfaces::msg::dds_::SetParametersResult_"):
    successful: bool
    reason: str


@dataclass
class ListParametersResult(IdlStruct, typename="rcl_interfaces::msg::dds_::ListParametersResult_"):
    names: sequence[str]
    prefixes: sequence[str]


# Services: the Cyclone header (guid, seq) as the first two members, then the body.
def srv(pkg, name, kind):
    return f"{pkg}::srv::dds_::{name}_{kind}_"


@dataclass
class ListParametersReq(IdlStruct, typename=srv("rcl_interfaces", "ListParameters", "Request")):
    guid: uint64
    seq: int64
    prefixes: sequence[str]
    depth: uint64


@dataclass
class ListParametersResp(IdlStruct, typename=srv("rcl_interfaces", "ListParameters", "Response")):
    guid: uint64
    seq: int64
    result: ListParametersResult


@dataclass
class GetParametersReq(IdlStruct, typename=srv("rcl_interfaces", "GetParameters", "Request")):
    guid: uint64
    seq: int64
    names: sequence[str]


@dataclass
class GetParametersResp(IdlStruct, typename=srv("rcl_interfaces", "GetParameters", "Response")):
    guid: uint64
    seq: int64
    values: sequence[ParameterValue]


@dataclass
class GetParameterTypesReq(IdlStruct, typename=srv("rcl_interfaces", "GetParameterTypes", "Request")):
    guid: uint64
    seq: int64
    names: sequence[str]


@dataclass
class GetParameterTypesResp(IdlStruct, typename=srv("rcl_interfaces", "GetParameterTypes", "Response")):
    guid: uint64
    seq: int64
    types: sequence[uint8]


@dataclass
class DescribeParametersReq(IdlStruct, typename=srv("rcl_interfaces", "DescribeParameters", "Request")):
    guid: uint64
    seq: int64
    names: sequence[str]


@dataclass
class DescribeParametersResp(IdlStruct, typename=srv("rcl_interfaces", "DescribeParameters", "Response")):
    guid: uint64
    seq: int64
    descriptors: sequence[ParameterDescriptor]


@dataclass
class SetParametersReq(IdlStruct, typename=srv("rcl_interfaces", "SetParameters", "Request")):
    guid: uint64
    seq: int64
    parameters: sequence[Parameter]


@dataclass
class SetParametersResp(IdlStruct, typename=srv("rcl_interfaces", "SetParameters", "Response")):
    guid: uint64
    seq: int64
    results: sequence[SetParametersResult]


@dataclass
class SetParametersAtomicallyReq(IdlStruct, typename=srv("rcl_interfaces", "SetParametersAtomically", "Request")):
    guid: uint64
    seq: int64
    parameters: sequence[Parameter]


@dataclass
class SetParametersAtomicallyResp(IdlStruct, typename=srv("rcl_interfaces", "SetParametersAtomically", "Response")):
    guid: uint64
    seq: int64
    result: SetParametersResult


@dataclass
class TriggerReq(IdlStruct, typename=srv("std_srvs", "Trigger", "Request")):
    guid: uint64
    seq: int64
    structure_needs_at_least_one_member: uint8


@dataclass
class TriggerResp(IdlStruct, typename=srv("std_srvs", "Trigger", "Response")):
    guid: uint64
    seq: int64
    success: bool
    message: str


SERVICES = {
    "list_parameters": (ListParametersReq, ListParametersResp),
    "get_parameters": (GetParametersReq, GetParametersResp),
    "get_parameter_types": (GetParameterTypesReq, GetParameterTypesResp),
    "describe_parameters": (DescribeParametersReq, DescribeParametersResp),
    "set_parameters": (SetParametersReq, SetParametersResp),
    "set_parameters_atomically": (SetParametersAtomicallyReq, SetParametersAtomicallyResp),
    "start": (TriggerReq, TriggerResp),
    "stop": (TriggerReq, TriggerResp),
}

# rmw_cyclonedds: one process-wide request counter for all clients.
SEQ = itertools.count(1)

PARAMETER_DOUBLE = 3
PARAMETER_BOOL = 1


def value(type_, **kw):
    v = dict(type=type_, bool_value=False, integer_value=0, double_value=0.0, string_value="",
             byte_array_value=[], bool_array_value=[], integer_array_value=[], double_array_value=[],
             string_array_value=[])
    v.update(kw)
    return ParameterValue(**v)


def double(name, x):
    return Parameter(name=name, value=value(PARAMETER_DOUBLE, double_value=x))


def boolean(name, b):
    return Parameter(name=name, value=value(PARAMETER_BOOL, bool_value=b))


def guid_hex(key):
    """A cyclonedds builtin endpoint key (uuid.UUID) as 01.0f.…|…."""
    b = key.bytes
    return ".".join(f"{x:02x}" for x in b[:12]) + "|" + ".".join(f"{x:02x}" for x in b[12:])


class Client:
    """One service client; `types` = (request, response) IdlStructs, else SERVICES[service]."""

    def __init__(self, dp, qos, fqn, service, client_id, types=None):
        self.service = service
        self.id = client_id
        req_t, resp_t = types or SERVICES[service]
        self.req_t = req_t
        self.w = DataWriter(dp, Topic(dp, f"rq{fqn}/{service}Request", req_t, qos=qos), qos=qos)
        self.r = DataReader(dp, Topic(dp, f"rr{fqn}/{service}Reply", resp_t, qos=qos), qos=qos)
        self.heard = []  # every reply sample on the topic: (guid, seq) or "undecodable"

    def matched(self):
        return bool(self.w.get_matched_subscriptions()) and bool(self.r.get_matched_publications())

    def endpoints(self):
        """GUIDs of the node's request reader and reply writer, as matched."""
        out = {}
        for h in self.w.get_matched_subscriptions():
            d = self.w.get_matched_subscription_data(h)
            if d is not None:
                out.setdefault("request_readers", []).append(guid_hex(d.key))
        for h in self.r.get_matched_publications():
            d = self.r.get_matched_publication_data(h)
            if d is not None:
                out.setdefault("reply_writers", []).append(guid_hex(d.key))
        return out

    def drain(self):
        got = []
        while True:
            try:
                s = self.r.take(N=1)
            except Exception as e:  # another layout's reply (e.g. a Fast DDS client's) may not decode
                self.heard.append({"undecodable": str(e)[:120]})
                continue
            if not s:
                return got
            s = s[0]
            self.heard.append({"guid": s.guid, "seq": s.seq})
            got.append(s)

    def call(self, timeout=5.0, linger=0.05, **body):
        seq = next(SEQ)
        t0 = time.monotonic()
        self.w.write(self.req_t(guid=self.id, seq=seq, **body))
        mine = []
        end = t0 + timeout
        ms = None
        while time.monotonic() < end:
            for s in self.drain():
                if s.guid == self.id:  # rmw_cyclonedds: keep only replies with our own id
                    mine.append(s)
            if any(s.seq == seq for s in mine):
                ms = (time.monotonic() - t0) * 1e3
                if linger:
                    # A duplicate reply would show up here.
                    time.sleep(linger)
                    mine += [s for s in self.drain() if s.guid == self.id]
                break
            time.sleep(0.002)
        reply = next((s for s in mine if s.seq == seq), None)
        body_out = None
        if reply is not None:
            body_out = {k: v for k, v in asdict(reply).items() if k not in ("guid", "seq")}
        return {
            "service": self.service,
            "guid": self.id,
            "seq": seq,
            "ms": ms,
            "reply": body_out,
            "reply_header": [reply.guid, reply.seq] if reply is not None else None,
            "mine": [[s.guid, s.seq] for s in mine],
        }


def open_participant(domain, loopback):
    """(domain handle to keep alive or None, participant); `loopback`: 127.0.0.1 only."""
    dom = None
    if loopback:
        cfg = """<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>
        <AllowMulticast>spdp</AllowMulticast></General>
        <Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>60</MaxAutoParticipantIndex>
        <Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>"""
        dom = Domain(domain, cfg)
    return dom, DomainParticipant(domain)


def service_qos():
    """rmw_qos_profile_services_default, in XCDR1."""
    return Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(10),
               Policy.Durability.Volatile, Policy.DataRepresentation(use_cdrv0_representation=True))


def client_ids(rng, n):
    """Client ids as rmw_cyclonedds' instance handles: arbitrary 64-bit values; the first has the
    top bit set, so a signed/unsigned or byte-order slip in the echo would show."""
    return [(1 << 63) | rng.getrandbits(62)] + [rng.getrandbits(64) for _ in range(n - 1)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--fqn", required=True, help="the node's fully qualified name, e.g. /robot1/flow_docking")
    ap.add_argument("--loopback", action="store_true", help="configure Cyclone for 127.0.0.1 only")
    ap.add_argument("--match-timeout", type=float, default=20.0)
    ap.add_argument("--soak", type=float, default=0.0,
                    help="then call get_parameters for this long (to overlap another client's calls)")
    a = ap.parse_args()

    dom, dp = open_participant(a.domain, a.loopback)  # noqa: F841 (dom keeps the configured domain alive)
    qos = service_qos()
    ids = client_ids(random.Random(), len(SERVICES))
    clients = {name: Client(dp, qos, a.fqn, name, ids[i]) for i, name in enumerate(SERVICES)}

    end = time.monotonic() + a.match_timeout
    while time.monotonic() < end and not all(c.matched() for c in clients.values()):
        time.sleep(0.05)
    unmatched = [n for n, c in clients.items() if not c.matched()]
    if unmatched:
        print(json.dumps({"error": f"not matched within {a.match_timeout} s: {unmatched}"}))
        return 1

    c = clients
    calls = [
        c["list_parameters"].call(prefixes=[], depth=0),
        c["get_parameter_types"].call(names=["gain", "patch.angles", "use_sim_time", "no_such_parameter"]),
        c["describe_parameters"].call(names=["divergence_ref", "autostart"]),
        c["get_parameters"].call(names=["gain", "divergence_ref", "max_accel"]),
        c["set_parameters"].call(parameters=[double("gain", 0.7)]),
        c["set_parameters"].call(parameters=[double("gain", -3.0)]),
        c["get_parameters"].call(names=["gain"]),
        c["set_parameters_atomically"].call(parameters=[double("divergence_ref", 0.8), double("max_accel", 0.6)]),
        c["set_parameters_atomically"].call(parameters=[double("gain", 0.9), boolean("autostart", True)]),
        c["get_parameters"].call(names=["gain", "divergence_ref", "max_accel"]),
        c["start"].call(structure_needs_at_least_one_member=0),
        c["stop"].call(structure_needs_at_least_one_member=0),
    ]
    # Soak: the values this peer set must read back, call after call.
    soak = {"calls": 0, "bad": 0, "missing": 0, "t_first": None, "t_last": None}
    end = time.monotonic() + a.soak
    while time.monotonic() < end:
        r = c["get_parameters"].call(timeout=3.0, linger=0.0, names=["gain", "divergence_ref"])
        now = time.time()
        soak["t_first"] = soak["t_first"] or now
        soak["t_last"] = now
        soak["calls"] += 1
        if r["reply"] is None:
            soak["missing"] += 1
        elif [v["double_value"] for v in r["reply"]["values"]] != [0.7, 0.8]:
            soak["bad"] += 1
    # Replies still arriving for other clients (e.g. a concurrent Fast DDS client) are heard too.
    time.sleep(0.2)
    for cl in clients.values():
        cl.drain()
    report = {
        "participant": guid_hex(dp.guid) if hasattr(dp, "guid") else None,
        "calls": calls,
        "soak": soak,
        "endpoints": {n: cl.endpoints() for n, cl in clients.items()},
        "ids": {n: cl.id for n, cl in clients.items()},
        "heard": {n: cl.heard for n, cl in clients.items()},
    }
    json.dump(report, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
