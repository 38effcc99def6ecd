#!/usr/bin/env python3
"""A simulated camera + robot base on Eclipse Cyclone DDS (PyPI cyclonedds), independent of
RustDDS, for the interop test of the flow_docking node (tests/ros_cyclone.rs).

It publishes sensor_msgs/Image (rgb8, a fronto-parallel textured wall rendered for a pinhole
camera) and sensor_msgs/CameraInfo with ROS 2 type names and XCDR1 (classic CDR, as
rmw_cyclonedds), subscribes cmd_vel (geometry_msgs/Twist or TwistStamped), integrates a
first-order vehicle, and listens to the node's ~/tau (std_msgs/Float64) and ~/status
(flow_docking_msgs/msg/DockingStatus, whose IDL is built here from msgs/msg/DockingStatus.msg, so the
wire layout of the .msg file is checked against the Rust struct). At the end it prints one JSON
object with everything it saw, for the Rust test to check values, not just counts.
"""

import argparse
import json
import math
import re
import sys
import time
from dataclasses import dataclass

import numpy as np
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct, make_idl_struct
from cyclonedds.idl import _machinery
from cyclonedds.idl.types import array, float64, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

# Stock packing of sequence<uint8> is struct.pack of one Python int per byte; a 640x480 rgb8
# frame would cost tens of ms. Serialise byte strings as one block (same wire format).
_orig_ser = _machinery.PlainCdrV2SequenceOfPrimitiveMachine.serialize


def _fast_ser(self, buffer, value, *a, **k):
    if self.size == 1 and isinstance(value, (bytes, bytearray, memoryview)):
        buffer.align(4)
        buffer.write('I', 4, len(value))
        buffer.write_bytes(value)
        return
    return _orig_ser(self, buffer, value, *a, **k)


_machinery.PlainCdrV2SequenceOfPrimitiveMachine.serialize = _fast_ser


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
class RegionOfInterest(IdlStruct, typename="sensor_msgs::msg::dds_::RegionOfInterest_"):
    x_offset: uint32
    y_offset: uint32
    height: uint32
    width: uint32
    do_rectify: bool


@dataclass
class CameraInfo(IdlStruct, typename="sensor_msgs::msg::dds_::CameraInfo_"):
    header: Header
    height: uint32
    width: uint32
    distortion_model: str
    d: sequence[float64]
    k: array[float64, 9]
    r: array[float64, 9]
    p: array[float64, 12]
    binning_x: uint32
    binning_y: uint32
    roi: RegionOfInterest


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header
    twist: Twist


@dataclass
class Float64(IdlStruct, typename="std_msgs::msg::dds_::Float64_"):
    data: float64


PRIMS = {"float64": float64, "uint32": uint32, "int32": int32, "uint8": uint8, "bool": bool, "string": str}


def struct_from_msg(path, typename):
    """An IdlStruct built from a .msg file (primitives, arrays of primitives, std_msgs/Header)."""
    fields = {}
    for line in open(path):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([\w/]+)(\[\])?\s+(\w+)", line)
        if not m:
            raise ValueError(f"{path}: cannot parse '{line}'")
        t, arr, name = m.groups()
        base = Header if t in ("std_msgs/Header", "Header") else PRIMS[t]
        fields[name] = sequence[base] if arr else base
    return make_idl_struct(typename.split("::")[-1], typename, fields)


def wall_texture(seed, n=1024):
    """Smooth random texture (band-limited noise, features of a few cm on a 4 m wall)."""
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((n, n))
    f = np.fft.fftfreq(n)
    r = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    spec = np.fft.fft2(noise) * np.exp(-(r / 0.02) ** 2) * (r > 0.001)
    t = np.real(np.fft.ifft2(spec))
    t = (t - t.mean()) / t.std()
    return np.clip(128 + 50 * t, 0, 255).astype(np.float32)


class Renderer:
    """Pinhole view of the fronto-parallel wall x_wall - x ahead: pixel (u, v) sees the wall
    point ((u - cx) Z / f, (v - cy) Z / f); separable bilinear texture lookup."""

    def __init__(self, w, h, hfov_deg, seed, wall_m=4.0):
        self.w, self.h = w, h
        self.f = 0.5 * w / math.tan(math.radians(hfov_deg) / 2)
        self.cx, self.cy = (w - 1) / 2, (h - 1) / 2
        self.tex = wall_texture(seed)
        self.n = self.tex.shape[0]
        self.scale = self.n / wall_m
        self.xn = (np.arange(w) - self.cx) / self.f
        self.yn = (np.arange(h) - self.cy) / self.f

    def render(self, z):
        n = self.n
        u = np.clip(self.xn * z * self.scale + n / 2, 0, n - 1.001)
        v = np.clip(self.yn * z * self.scale + n / 2, 0, n - 1.001)
        u0, v0 = u.astype(np.int64), v.astype(np.int64)
        fu, fv = (u - u0).astype(np.float32), (v - v0).astype(np.float32)
        rows = self.tex[v0] * (1 - fv)[:, None] + self.tex[v0 + 1] * fv[:, None]
        g = rows[:, u0] * (1 - fu)[None, :] + rows[:, u0 + 1] * fu[None, :]
        g8 = g.astype(np.uint8)
        # A slight colour tint, so the node's rgb8 → grey conversion is exercised.
        rgb = np.stack([g8, (g * 0.9).astype(np.uint8), (g * 0.8).astype(np.uint8)], axis=-1)
        return rgb.tobytes()


def stamp_of(t):
    sec = int(math.floor(t))
    return Time(sec=sec, nanosec=int((t - sec) * 1e9))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--distance", type=float, default=2.0, help="initial camera distance to the wall (m)")
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--hfov", type=float, default=60.0)
    ap.add_argument("--stamped", action="store_true")
    ap.add_argument("--node", default="flow_docking")
    ap.add_argument("--msg", required=True, help="path of msgs/msg/DockingStatus.msg")
    ap.add_argument("--loopback", action="store_true", help="configure Cyclone for 127.0.0.1 only")
    a = ap.parse_args()

    if a.loopback:
        cfg = """<CycloneDDS><Domain id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>
        <AllowMulticast>spdp</AllowMulticast></General>
        <Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>60</MaxAutoParticipantIndex>
        <Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>"""
        dom = Domain(a.domain, cfg)  # noqa: F841 (keeps the configured domain alive)
    dp = DomainParticipant(a.domain)
    xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)
    cam_qos = Qos(Policy.Reliability.Reliable(duration(milliseconds=50)), Policy.History.KeepLast(5),
                  Policy.Durability.Volatile, xcdr1)
    in_qos = Qos(Policy.Reliability.Reliable(duration(milliseconds=50)), Policy.History.KeepLast(50),
                 Policy.Durability.Volatile, xcdr1)
    img_w = DataWriter(dp, Topic(dp, "rt/camera/image_raw", Image, qos=cam_qos), qos=cam_qos)
    info_w = DataWriter(dp, Topic(dp, "rt/camera/camera_info", CameraInfo, qos=cam_qos), qos=cam_qos)
    cmd_t = TwistStamped if a.stamped else Twist
    cmd_r = DataReader(dp, Topic(dp, "rt/cmd_vel", cmd_t, qos=in_qos), qos=in_qos)
    tau_r = DataReader(dp, Topic(dp, f"rt/{a.node}/tau", Float64, qos=in_qos), qos=in_qos)
    Status = struct_from_msg(a.msg, "flow_docking_msgs::msg::dds_::DockingStatus_")
    st_r = DataReader(dp, Topic(dp, f"rt/{a.node}/status", Status, qos=in_qos), qos=in_qos)

    ren = Renderer(a.width, a.height, a.hfov, seed=7)
    k = [ren.f, 0, ren.cx, 0, ren.f, ren.cy, 0, 0, 1]
    p = [ren.f, 0, ren.cx, 0, 0, ren.f, ren.cy, 0, 0, 0, 1, 0]

    z, v, v_cmd, last_cmd = a.distance, 0.0, 0.0, None
    lag, max_acc = 0.1, 2.0
    frames, cmds, taus, statuses = [], [], [], []
    t0 = time.time()
    t_prev = t0
    period = 1.0 / a.fps
    next_t = t0
    moved_and_stopped_since = None
    render_ms = []
    # Readers poll in their own thread (1 ms), so receipt times are not quantised to the frame
    # period; the render/publish loop below only reads the latest command.
    import threading
    lock = threading.Lock()
    latest = {"v": 0.0, "at": None}
    stop = threading.Event()

    def read_loop():
        while not stop.is_set():
            got = False
            for s in cmd_r.take(N=100):
                got = True
                now = time.time()
                if a.stamped:
                    vx = s.twist.linear.x
                    c = {"t": now - t0, "v": vx, "stamp": s.header.stamp.sec + s.header.stamp.nanosec * 1e-9,
                         "frame_id": s.header.frame_id, "wz": s.twist.angular.z}
                else:
                    vx = s.linear.x
                    c = {"t": now - t0, "v": vx, "wz": s.angular.z}
                with lock:
                    cmds.append(c)
                    latest["v"], latest["at"] = (vx if math.isfinite(vx) else 0.0), now
            for s in tau_r.take(N=100):
                got = True
                taus.append({"t": time.time() - t0, "tau": s.data})
            for s in st_r.take(N=100):
                got = True
                statuses.append({"t": time.time() - t0, "stamp": s.header.stamp.sec + s.header.stamp.nanosec * 1e-9,
                                 "state": s.state, "reason": s.reason, "tau": s.tau, "divergence": s.divergence,
                                 "divergence_ref": s.divergence_ref, "foe_x": s.foe_x, "foe_y": s.foe_y,
                                 "commanded_speed": s.commanded_speed, "n_patches": len(s.patch_divergence),
                                 "total_vectors": s.total_vectors, "tau_source": s.tau_source,
                                 "tau_field": s.tau_field, "standoff_estimate": s.standoff_estimate,
                                 "measured_speed": s.measured_speed})
            if not got:
                time.sleep(0.001)

    reader = threading.Thread(target=read_loop, daemon=True)
    reader.start()
    while time.time() - t0 < a.duration:
        now = time.time()
        with lock:
            v_cmd, last_cmd = latest["v"], latest["at"]
        if last_cmd is None or now - last_cmd > 0.5:
            v_cmd = 0.0
        dt = now - t_prev
        t_prev = now
        acc = max(-max_acc, min(max_acc, (v_cmd - v) / lag))
        v = v + acc * dt
        if abs(v) < 1e-4 and v_cmd == 0.0:
            v = 0.0
        z -= v * dt
        if z <= 0.02:
            frames.append({"t": now - t0, "z": z, "v": v, "stamp": now})
            break
        r0 = time.time()
        data = ren.render(z)
        render_ms.append((time.time() - r0) * 1e3)
        hdr = Header(stamp=stamp_of(now), frame_id="camera_optical_frame")
        info_w.write(CameraInfo(header=hdr, height=a.height, width=a.width, distortion_model="plumb_bob",
                                d=[0.0] * 5, k=k, r=[1, 0, 0, 0, 1, 0, 0, 0, 1], p=p, binning_x=0, binning_y=0,
                                roi=RegionOfInterest(0, 0, 0, 0, False)))
        img_w.write(Image(header=hdr, height=a.height, width=a.width, encoding="rgb8", is_bigendian=0,
                          step=3 * a.width, data=data))
        frames.append({"t": now - t0, "z": z, "v": v, "stamp": now})
        if v > 0.02:
            moved_and_stopped_since = None
        if frames and max(f["v"] for f in frames[-3:]) < 1e-3 and any(f["v"] > 0.05 for f in frames):
            moved_and_stopped_since = moved_and_stopped_since or now
            if now - moved_and_stopped_since > 1.0:
                break
        next_t += period
        sl = next_t - time.time()
        if sl > 0:
            time.sleep(sl)
        else:
            next_t = time.time()
    stop.set()
    reader.join(timeout=1.0)
    def finite(x):
        # JSON has no NaN/Infinity: non-finite numbers (e.g. tau while no estimate) become null.
        if isinstance(x, float):
            return x if math.isfinite(x) else None
        if isinstance(x, dict):
            return {k: finite(v) for k, v in x.items()}
        if isinstance(x, list):
            return [finite(v) for v in x]
        return x

    json.dump(finite({"frames": frames, "cmds": cmds, "taus": taus, "statuses": statuses,
               "final_z": z, "render_ms_median": float(np.median(render_ms)) if render_ms else None}),
              sys.stdout, allow_nan=False)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
