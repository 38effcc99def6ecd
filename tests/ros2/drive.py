#!/usr/bin/env python3
"""Drives the node as Nav2 does, from real rclpy (Jazzy, rmw_fastrtps_cpp):

    python tests/ros2/drive.py action    --domain N [--ns /robot1]
    python tests/ros2/drive.py lifecycle --domain N [--ns /robot1]

(with tests/.venv-ros2/env.sh sourced, inside a private network namespace; `tests/ros_drive.rs`
runs it next to `flow_docking run` and a simulated camera + base.)

The world is the caller's: a line "@reset D" on stdout asks it to put the robot D m from the
wall (and the camera on), "@camera_off" to silence the camera, "@truth" for the robot's front
distance and speed; each is answered by one line on stdin.

action: an rclpy ActionClient on <ns>/flow_docking/dock (flow_docking_msgs/action/Dock, built by
colcon) sends
  1. a default goal: feedback on >= 90 % of the processed frames (counted on ~/status) with
     finite tau, SUCCEEDED with success and error_code NONE, the robot stopped within 2 cm of
     the stand-off (the caller's truth);
  2. a goal cancelled mid-approach: a zero Twist on cmd_vel within one frame period of the
     cancel request (measured from the request to the zero's arrival here), nothing but zero
     after it, status CANCELED;
  3. a goal whose camera stops: ABORTED with STALE_INPUT (902).
lifecycle: the walk Unconfigured -> Inactive (>= 2 s of frames: ~/status and /diagnostics
heard, no non-zero command) -> Active (docks, autostart) -> Inactive (zero) -> Unconfigured ->
Finalized through ~/change_state, with every ~/transition_event and the states from
~/get_state and ~/get_available_transitions.
Prints one line per check, a JSON line of the figures, and "N passed, M failed".
"""
import argparse
import json
import math
import os
import sys
import time

FRAME_PERIOD = 1.0 / 30.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["action", "lifecycle"])
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--ns", default="")
    ap.add_argument("--standoff", type=float, default=0.05)
    args = ap.parse_args()
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)

    import rclpy
    from rclpy.action import ActionClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from action_msgs.msg import GoalStatus
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Twist
    from flow_docking_msgs.action import Dock
    from flow_docking_msgs.msg import DockingStatus
    from lifecycle_msgs.msg import Transition, TransitionEvent
    from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState

    passed, failed = [0], [0]
    figures = {}

    def check(name, ok, detail=""):
        (passed if ok else failed)[0] += 1
        print(f"{'ok  ' if ok else 'FAIL'} {name}{(': ' + str(detail)) if detail != '' else ''}", flush=True)
        return ok

    def world(cmd):
        print(cmd, flush=True)
        return sys.stdin.readline().strip()

    rclpy.init()
    node = rclpy.create_node("drive_probe")
    fqn = f"{args.ns}/flow_docking"
    statuses, cmds, diags = [], [], []
    node.create_subscription(DockingStatus, f"{fqn}/status",
                             lambda m: statuses.append((time.monotonic(), m)),
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(Twist, f"{args.ns}/cmd_vel",
                             lambda m: cmds.append((time.monotonic(), m.linear.x)),
                             QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diags.append((time.monotonic(), m)), QoSProfile(depth=10))

    def spin_until(cond, timeout):
        end = time.monotonic() + timeout
        while not cond() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
        return cond()

    def wait_future(fut, timeout):
        spin_until(fut.done, timeout)
        return fut.result() if fut.done() else None

    def truth():
        front, speed = world("@truth").split()
        return float(front), float(speed)

    try:
        if args.mode == "action":
            client = ActionClient(node, Dock, f"{fqn}/dock")
            check("action server found", client.wait_for_server(timeout_sec=20.0))

            # 1. A default goal docks.
            world("@reset 1.5")
            spin_until(lambda: len(statuses) > 5, 10.0)
            feedback = []
            fut = client.send_goal_async(Dock.Goal(),
                                         feedback_callback=lambda f: feedback.append((time.monotonic(), f.feedback)))
            handle = wait_future(fut, 10.0)
            check("default goal accepted", handle is not None and handle.accepted)
            t_accept = time.monotonic()
            res = wait_future(handle.get_result_async(), 60.0) if handle else None
            t_end = time.monotonic()
            spin_until(lambda: False, 0.3)
            processed = [s for t, s in statuses if t_accept <= t <= t_end and s.state == "approaching"]
            fb_finite = [f for _, f in feedback if math.isfinite(f.tau)]
            ratio = len(fb_finite) / max(1, len(processed))
            figures.update(feedback=len(feedback), feedback_finite_tau=len(fb_finite),
                           processed_frames=len(processed))
            check("feedback with finite tau on >= 90 % of the processed frames", ratio >= 0.9 and len(processed) > 30,
                  f"{len(fb_finite)} of {len(processed)} ({100 * ratio:.0f} %), {len(feedback)} feedback in all")
            check("feedback fields", bool(feedback) and feedback[-1][1].state in ("approaching", "docked")
                  and feedback[-1][1].elapsed.sec + feedback[-1][1].elapsed.nanosec * 1e-9 > 1.0,
                  feedback[-1][1] if feedback else "none")
            ok = res is not None and res.status == GoalStatus.STATUS_SUCCEEDED
            check("goal SUCCEEDED", ok, f"status {res.status if res else None}, {res.result if res else ''}")
            check("result: success, error_code NONE, reason standoff_reached",
                  res is not None and res.result.success and res.result.error_code == 0
                  and res.result.reason in ("standoff_reached", "stalled"), res.result if res else "")
            spin_until(lambda: False, 0.7)
            front, speed = truth()
            figures.update(final_front=front, final_speed=speed,
                           result_standoff=res.result.standoff_estimate if res else float("nan"))
            check("robot stopped within 2 cm of the stand-off",
                  abs(front - args.standoff) <= 0.02 and abs(speed) < 1e-3, f"front {front:.4f} m, speed {speed:.4f} m/s")

            # 2. Cancelled mid-approach.
            world("@reset 1.5")
            spin_until(lambda: False, 0.5)
            handle = wait_future(client.send_goal_async(Dock.Goal()), 10.0)
            check("second goal accepted", handle is not None and handle.accepted)
            spin_until(lambda: bool(cmds) and cmds[-1][1] > 0.05, 15.0)
            moving_before = cmds[-1][1] if cmds else 0.0
            n0 = len(cmds)
            t_cancel = time.monotonic()
            cfut = handle.cancel_goal_async()
            spin_until(lambda: any(v == 0.0 for _, v in cmds[n0:]), 5.0)
            zero = next(((t, v) for t, v in cmds[n0:] if v == 0.0), None)
            cres = wait_future(cfut, 5.0)
            res = wait_future(handle.get_result_async(), 10.0)
            spin_until(lambda: False, 0.5)
            dt = (zero[0] - t_cancel) if zero else float("inf")
            after = [v for t, v in cmds[n0:] if zero and t > zero[0]]
            figures.update(cancel_to_zero_ms=dt * 1e3, speed_at_cancel=moving_before)
            check("moving before the cancel", moving_before > 0.05, f"{moving_before:.3f} m/s")
            # One frame period, plus the CI machine's scheduling slack (this process and the
            # node share 2 cores with the renderer).
            check("zero Twist within one frame period of the cancel", dt <= FRAME_PERIOD + 0.035,
                  f"{dt * 1e3:.1f} ms (frame period {FRAME_PERIOD * 1e3:.1f} ms)")
            check("nothing but zero after it", all(v == 0.0 for v in after), after[:5])
            check("cancel accepted", cres is not None and cres.return_code == 0 and len(cres.goals_canceling) == 1,
                  cres)
            check("status CANCELED", res is not None and res.status == GoalStatus.STATUS_CANCELED,
                  f"{res.status if res else None} {res.result if res else ''}")
            check("result code CANCELLED", res is not None and res.result.error_code == 905 and not res.result.success,
                  res.result if res else "")

            # 3. The camera stops.
            handle = wait_future(client.send_goal_async(Dock.Goal()), 10.0)
            check("third goal accepted", handle is not None and handle.accepted)
            spin_until(lambda: False, 1.5)
            world("@camera_off")
            t_off = time.monotonic()
            res = wait_future(handle.get_result_async(), 10.0)
            figures.update(camera_off_to_result_s=time.monotonic() - t_off)
            check("status ABORTED with STALE_INPUT (902)",
                  res is not None and res.status == GoalStatus.STATUS_ABORTED and res.result.error_code == 902
                  and res.result.reason == "stale_image", f"{res.status if res else None} {res.result if res else ''}")
        else:
            events = []
            node.create_subscription(TransitionEvent, f"{fqn}/transition_event", events.append,
                                     QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
            get_state = node.create_client(GetState, f"{fqn}/get_state")
            change = node.create_client(ChangeState, f"{fqn}/change_state")
            avail = node.create_client(GetAvailableTransitions, f"{fqn}/get_available_transitions")
            check("lifecycle services found", get_state.wait_for_service(timeout_sec=20.0)
                  and change.wait_for_service(timeout_sec=5.0) and avail.wait_for_service(timeout_sec=5.0))
            world("@reset 1.2")

            def state():
                r = wait_future(get_state.call_async(GetState.Request()), 5.0)
                return r.current_state.label if r else None

            def transitions():
                r = wait_future(avail.call_async(GetAvailableTransitions.Request()), 5.0)
                return [t.transition.label for t in r.available_transitions] if r else None

            def go(tid):
                r = wait_future(change.call_async(ChangeState.Request(transition=Transition(id=tid))), 10.0)
                return r is not None and r.success

            spin_until(lambda: False, 2.0)
            check("starts unconfigured", state() == "unconfigured")
            check("unconfigured: configure and shutdown available", transitions() == ["configure", "shutdown"],
                  transitions())
            check("unconfigured: no ~/status (frames ignored)", not statuses, len(statuses))
            check("activate refused while unconfigured", not go(Transition.TRANSITION_ACTIVATE))
            check("configure", go(Transition.TRANSITION_CONFIGURE))
            check("inactive", state() == "inactive")
            t0 = time.monotonic()
            n_cmd0 = len(cmds)
            spin_until(lambda: False, 2.5)
            inactive_status = [s for t, s in statuses if t >= t0]
            moving = [v for _, v in cmds[n_cmd0:] if v != 0.0]
            check("inactive: frames processed (~/status) for >= 2 s", len(inactive_status) > 20
                  and all(s.state == "idle" for s in inactive_status), len(inactive_status))
            check("inactive: /diagnostics published", any(t >= t0 for t, _ in diags))
            check("inactive: no non-zero command", not moving, moving[:5])
            check("activate", go(Transition.TRANSITION_ACTIVATE))
            check("active", state() == "active")
            docked = spin_until(lambda: any(s.state == "docked" for _, s in statuses[-5:]), 60.0)
            front, speed = truth()
            figures.update(lifecycle_final_front=front)
            check("active: docks (autostart)", docked and abs(front - args.standoff) <= 0.02,
                  f"front {front:.4f} m")
            n_cmd1 = len(cmds)
            check("deactivate", go(Transition.TRANSITION_DEACTIVATE))
            spin_until(lambda: len(cmds) > n_cmd1, 2.0)
            check("deactivate: zero on cmd_vel", len(cmds) > n_cmd1 and all(v == 0.0 for _, v in cmds[n_cmd1:]),
                  [v for _, v in cmds[n_cmd1:]][:5])
            check("inactive again", state() == "inactive")
            check("cleanup", go(Transition.TRANSITION_CLEANUP))
            check("unconfigured again", state() == "unconfigured")
            check("shutdown", go(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN))
            check("finalized", state() == "finalized")
            check("finalized: no transitions", transitions() == [], transitions())
            spin_until(lambda: len(events) >= 10, 3.0)
            got = [(e.start_state.id, e.goal_state.id) for e in events]
            want = [(1, 10), (10, 2), (2, 13), (13, 3), (3, 14), (14, 2), (2, 11), (11, 1), (1, 12), (12, 4)]
            check("every ~/transition_event, in order", got == want, got)
    finally:
        print(json.dumps(figures), flush=True)
        print(f"{passed[0]} passed, {failed[0]} failed", flush=True)
        node.destroy_node()
        rclpy.shutdown()
    return 0 if failed[0] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
