#!/usr/bin/env python3
"""The node as a ROS 2 citizen, seen from real rclpy (Jazzy, rmw_fastrtps_cpp):

    python tests/ros2/citizen.py --node target/release/flow_docking --domain N

(with tests/.venv-ros2/env.sh sourced, inside a private network namespace or with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; `tests/ros_rclpy.rs` runs it.)

Starts the node under the namespace /robot1 and checks:
* /rosout carries its log under the logger name robot1.flow_docking (INFO, file and line);
* /parameter_events: a parameter set through rcl_interfaces/SetParameters is announced in
  changed_parameters with node /robot1/flow_docking, and a refused value is not;
  the start-up declarations (new_parameters) are counted;
* the default topics moved with the namespace: the node subscribes
  /robot1/camera/image_raw and publishes /robot1/cmd_vel, and nothing on /cmd_vel;
* no "ROS_DISTRO is not set" warning on start.
Prints one line per check and "N passed, M failed"; exit status 0 only if all passed.
"""
import argparse
import os
import subprocess
import sys
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--node", required=True)
    ap.add_argument("--domain", type=int, default=143)
    args = ap.parse_args()
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)

    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rcl_interfaces.msg import Log, ParameterEvent, Parameter, ParameterValue, ParameterType
    from rcl_interfaces.srv import SetParameters

    passed, failed = [0], [0]

    def check(name, ok, detail=""):
        (passed if ok else failed)[0] += 1
        print(f"{'ok  ' if ok else 'FAIL'} {name}{(': ' + detail) if detail else ''}", flush=True)

    rclpy.init()
    probe = rclpy.create_node("citizen_probe")
    logs, events = [], []
    probe.create_subscription(
        Log,
        "/rosout",
        logs.append,
        QoSProfile(
            depth=1000,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
            history=HistoryPolicy.KEEP_LAST,
        ),
    )
    probe.create_subscription(
        ParameterEvent,
        "/parameter_events",
        events.append,
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
    )

    def spin_until(cond, timeout):
        end = time.monotonic() + timeout
        while not cond() and time.monotonic() < end:
            rclpy.spin_once(probe, timeout_sec=0.05)
        return cond()

    # Give the probe's readers a moment to be discoverable, then start the node.
    spin_until(lambda: False, 1.0)
    env = dict(os.environ)
    env.pop("ROS_DISTRO", None)
    node = subprocess.Popen(
        [args.node, "run", "--ros-args", "-r", "__ns:=/robot1", "--log-level", "info"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        name = "robot1.flow_docking"
        ok = spin_until(lambda: any(l.name == name and "listening on" in l.msg for l in logs), 20.0)
        line = next((l for l in logs if l.name == name and "listening on" in l.msg), None)
        check(
            "/rosout: the start-up line under robot1.flow_docking",
            ok and line.level == Log.INFO and line.file.endswith(".rs") and line.line > 0,
            repr(line.msg) if line else f"{len(logs)} records, names {sorted({l.name for l in logs})}",
        )
        check(
            "the namespace moved the image topic",
            line is not None and "/robot1/camera/image_raw" in line.msg,
            line.msg if line else "",
        )

        # The graph: topics of the namespaced node.
        def topics():
            return dict(probe.get_topic_names_and_types())

        spin_until(lambda: "/robot1/cmd_vel" in topics(), 10.0)
        t = topics()
        check("/robot1/cmd_vel and /robot1/camera/image_raw in the graph",
              "/robot1/cmd_vel" in t and "/robot1/camera/image_raw" in t,
              str(sorted(k for k in t if k.startswith("/robot1"))))
        check("no /cmd_vel or /camera/image_raw outside the namespace",
              "/cmd_vel" not in t and "/camera/image_raw" not in t)

        declared = [e for e in events if e.node == "/robot1/flow_docking" and e.new_parameters]
        print(f"     start-up declarations heard: {len(declared)} (those sent before discovery are lost, as with rclcpp)")

        # A parameter change, then a refused one.
        cli = probe.create_client(SetParameters, "/robot1/flow_docking/set_parameters")
        check("set_parameters service found", cli.wait_for_service(timeout_sec=10.0))

        def set_double(name, value):
            req = SetParameters.Request()
            req.parameters = [Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))]
            fut = cli.call_async(req)
            spin_until(fut.done, 10.0)
            return fut.result().results[0] if fut.done() and fut.result() else None

        r = set_double("gain", 0.4)
        check("gain := 0.4 accepted", r is not None and r.successful, r.reason if r else "no reply")

        def changed(name):
            return [
                p.value.double_value
                for e in events
                if e.node == "/robot1/flow_docking"
                for p in e.changed_parameters
                if p.name == name
            ]

        ok = spin_until(lambda: 0.4 in changed("gain"), 5.0)
        check("/parameter_events: gain changed to 0.4 by /robot1/flow_docking", ok, str(changed("gain")))
        r = set_double("gain", -3.0)
        check("gain := -3 refused", r is not None and not r.successful, r.reason if r else "no reply")
        spin_until(lambda: False, 1.0)
        check("a refused value is not announced", -3.0 not in changed("gain"), str(changed("gain")))
        ok = spin_until(lambda: any(l.name == name and "parameter gain set" in l.msg for l in logs), 5.0)
        check("/rosout: the change logged", ok)
    finally:
        node.terminate()
        try:
            out, _ = node.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            node.kill()
            out, _ = node.communicate()
    check("no ROS_DISTRO warning on start", "ROS_DISTRO is not set" not in out,
          next((l for l in out.splitlines() if "ROS_DISTRO" in l), ""))
    print(f"{passed[0]} passed, {failed[0]} failed", flush=True)
    probe.destroy_node()
    rclpy.shutdown()
    return 0 if failed[0] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
