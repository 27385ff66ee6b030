"""PyPI roslibpy against the gateway: subscribe to /odom and see the robot move under Twists
published with roslibpy.Topic; engage the e-stop with roslibpy.Service and see commands refused;
release it and drive again; stay connected while idle for three idle timeouts (pings answered).

Usage: python tests/gateway/roslibpy_test.py target/release/spiketrack-gateway
"""
import json
import re
import subprocess
import sys
import threading
import time

import roslibpy


def start(binary, *extra):
    p = subprocess.Popen([binary, "--bind", "127.0.0.1:0", *extra], stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 10
    while time.time() < deadline:
        line = p.stderr.readline()
        m = re.search(r"listening on ws://([0-9.]+):([0-9]+)", line)
        if m:
            threading.Thread(target=lambda: [None for _ in p.stderr], daemon=True).start()
            return p, m.group(1), int(m.group(2))
    p.kill()
    sys.exit("gateway did not start")


def check(cond, msg):
    if not cond:
        print("FAIL: " + msg)
        sys.exit(1)
    print("ok: " + msg)


def main():
    proc, host, port = start(sys.argv[1], "--idle-timeout-ms", "1500")
    try:
        ros = roslibpy.Ros(host=host, port=port)
        ros.run(timeout=10)
        check(ros.is_connected, "roslibpy connected")
        odom = []
        roslibpy.Topic(ros, "/odom", "nav_msgs/Odometry").subscribe(odom.append)
        cmd = roslibpy.Topic(ros, "/cmd_vel", "geometry_msgs/Twist")
        twist = roslibpy.Message({"linear": {"x": 0.3, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.5}})
        for _ in range(30):
            cmd.publish(twist)
            time.sleep(0.05)
        time.sleep(0.3)
        check(len(odom) >= 10, f"roslibpy received {len(odom)} /odom messages")
        p = odom[-1]["pose"]["pose"]
        check(p["position"]["x"] > 0.1 and p["orientation"]["z"] > 0.05,
              f"robot moved and turned: x = {p['position']['x']:.3f} m, qz = {p['orientation']['z']:.3f}")
        estop = roslibpy.Service(ros, "/gateway/estop", "std_srvs/SetBool")
        r = estop.call(roslibpy.ServiceRequest({"data": True}), timeout=5)
        check(r["success"], "e-stop engaged through roslibpy.Service")
        for _ in range(10):
            cmd.publish(twist)
            time.sleep(0.05)
        status = roslibpy.Service(ros, "/gateway/get_status", "std_srvs/Trigger")
        st = json.loads(status.call(roslibpy.ServiceRequest({}), timeout=5)["message"])
        check(st["estop"] and st["output"]["linear_x"] == 0.0 and st["rejected"] >= 10,
              f"commands refused while latched ({st['rejected']} rejected)")
        estop.call(roslibpy.ServiceRequest({"data": False}), timeout=5)
        for _ in range(10):
            cmd.publish(twist)
            time.sleep(0.05)
        st = json.loads(status.call(roslibpy.ServiceRequest({}), timeout=5)["message"])
        check(not st["estop"] and st["output"]["linear_x"] > 0.0, "released: driving again")
        # the gateway closes websockets silent for the idle timeout (here 1.5 s), pinging at a third
        # of it: roslibpy (autobahn) answers the pings, so an idle client stays connected
        time.sleep(4.5)
        st = json.loads(status.call(roslibpy.ServiceRequest({}), timeout=5)["message"])
        check(ros.is_connected and st["connections"]["open"] == 1,
              "an idle roslibpy client answers pings: connected after 3 idle timeouts")
        ros.terminate()
    finally:
        proc.terminate()
        proc.wait(timeout=5)


if __name__ == "__main__":
    main()
