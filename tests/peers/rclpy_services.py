#!/usr/bin/env python3
"""A real ROS 2 Jazzy client (rclpy on rmw_fastrtps_cpp, i.e. Fast DDS's "enhanced" service
layout) calling every service of `flow_docking run`, for tests/ros_services.rs, which runs it
at the same time as tests/peers/cyclone_services.py against one node:

    . tests/.venv-ros2/env.sh && python tests/peers/rclpy_services.py --domain N --fqn /robot1/flow_docking

(inside a private network namespace, or with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.)

Calls list/get/describe/get_types parameters, set_parameters (max_decel: a good value, then a
bad one), set_parameters_atomically (min_speed + stop_latency; then max_decel + the read-only
autostart: refused), get_parameters after each, start and stop; then, for --soak seconds, calls
get_parameters over and over (counting wrong or missing replies), so that its calls overlap the
Cyclone peer's. Uses other parameters than the Cyclone peer, so both can run at once. Prints one
JSON object (each call's decoded reply, the soak's counts and wall-clock window).
"""
import argparse
import json
import os
import sys
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--fqn", required=True)
    ap.add_argument("--soak", type=float, default=0.0)
    a = ap.parse_args()
    os.environ["ROS_DOMAIN_ID"] = str(a.domain)

    import rclpy
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import (DescribeParameters, GetParameters, GetParameterTypes, ListParameters,
                                    SetParameters, SetParametersAtomically)
    from std_srvs.srv import Trigger

    rclpy.init()
    node = rclpy.create_node("services_probe")
    types = {
        "list_parameters": ListParameters,
        "get_parameters": GetParameters,
        "get_parameter_types": GetParameterTypes,
        "describe_parameters": DescribeParameters,
        "set_parameters": SetParameters,
        "set_parameters_atomically": SetParametersAtomically,
        "start": Trigger,
        "stop": Trigger,
    }
    clients = {n: node.create_client(t, f"{a.fqn}/{n}") for n, t in types.items()}
    t0 = time.monotonic()
    missing = [n for n, c in clients.items() if not c.wait_for_service(timeout_sec=20.0)]
    if missing:
        print(json.dumps({"error": f"services not found: {missing}"}))
        return 1
    found_s = time.monotonic() - t0

    def call(name, req, timeout=5.0):
        t = time.monotonic()
        fut = clients[name].call_async(req)
        end = t + timeout
        while not fut.done() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
        return (fut.result() if fut.done() else None), (time.monotonic() - t) * 1e3

    def dbl(name, x):
        return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=x))

    def boolean(name, b):
        return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=b))

    def value(v):
        return {"type": v.type, "bool_value": v.bool_value, "integer_value": v.integer_value,
                "double_value": v.double_value, "string_value": v.string_value,
                "double_array_value": list(v.double_array_value)}

    def result(r):
        return {"successful": r.successful, "reason": r.reason}

    calls = []

    def record(name, req, decode):
        resp, ms = call(name, req)
        calls.append({"service": name, "ms": ms, "reply": decode(resp) if resp is not None else None})

    record("list_parameters", ListParameters.Request(prefixes=[], depth=0),
           lambda r: {"result": {"names": list(r.result.names), "prefixes": list(r.result.prefixes)}})
    record("get_parameter_types",
           GetParameterTypes.Request(names=["gain", "patch.angles", "use_sim_time", "no_such_parameter"]),
           lambda r: {"types": list(r.types)})
    record("describe_parameters", DescribeParameters.Request(names=["divergence_ref", "autostart"]),
           lambda r: {"descriptors": [{"name": d.name, "type": d.type, "description": d.description,
                                       "read_only": d.read_only,
                                       "floating_point_range": [{"from_value": f.from_value, "to_value": f.to_value}
                                                                for f in d.floating_point_range]}
                                      for d in r.descriptors]})
    get = lambda names: GetParameters.Request(names=names)  # noqa: E731
    values = lambda r: {"values": [value(v) for v in r.values]}  # noqa: E731
    record("get_parameters", get(["max_decel", "min_speed", "stop_latency"]), values)
    record("set_parameters", SetParameters.Request(parameters=[dbl("max_decel", 1.2)]),
           lambda r: {"results": [result(x) for x in r.results]})
    record("set_parameters", SetParameters.Request(parameters=[dbl("max_decel", -1.0)]),
           lambda r: {"results": [result(x) for x in r.results]})
    record("get_parameters", get(["max_decel"]), values)
    record("set_parameters_atomically",
           SetParametersAtomically.Request(parameters=[dbl("min_speed", 0.01), dbl("stop_latency", 0.15)]),
           lambda r: {"result": result(r.result)})
    record("set_parameters_atomically",
           SetParametersAtomically.Request(parameters=[dbl("max_decel", 1.5), boolean("autostart", True)]),
           lambda r: {"result": result(r.result)})
    record("get_parameters", get(["max_decel", "min_speed", "stop_latency"]), values)
    record("start", Trigger.Request(), lambda r: {"success": r.success, "message": r.message})
    record("stop", Trigger.Request(), lambda r: {"success": r.success, "message": r.message})

    # Soak: the values this peer set must read back, call after call.
    soak = {"calls": 0, "bad": 0, "missing": 0, "t_first": None, "t_last": None}
    end = time.monotonic() + a.soak
    while time.monotonic() < end:
        resp, _ = call("get_parameters", get(["max_decel", "min_speed"]), timeout=3.0)
        now = time.time()
        soak["t_first"] = soak["t_first"] or now
        soak["t_last"] = now
        soak["calls"] += 1
        if resp is None:
            soak["missing"] += 1
        elif [v.double_value for v in resp.values] != [1.2, 0.01]:
            soak["bad"] += 1

    print(json.dumps({"found_s": found_s, "calls": calls, "soak": soak}))
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
