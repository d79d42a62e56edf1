"""Read an arm through UR's RTDE with the ``ur_rtde`` client, as a program written for a real UR does.

    python -m lab.rtde_read --host 127.0.0.1 --samples 250 [--out read.jsonl]

Nothing here knows the arm is simulated: it asks the Dashboard server for the PolyScope version and
the robot mode, connects ``RTDEReceiveInterface`` (its default recipe, at the rate it picks from the
controller version) and prints one JSON line per tick it read, then a summary line. A tick is kept
only where the timestamp read before and after its fields is the same (the fields of one package).
"""
import argparse
import json
import sys
import time

import dashboard_client
import rtde_receive


def read(host: str, samples: int, timeout_s: float) -> tuple[dict, list[dict]]:
    dash = dashboard_client.DashboardClient(host)
    dash.connect()
    head = {"polyscope": dash.polyscopeVersion(), "robotmode": dash.robotmode(), "safetymode": dash.safetymode()}
    dash.disconnect()
    receiver = rtde_receive.RTDEReceiveInterface(host)
    rows, last, deadline = [], None, time.monotonic() + timeout_s
    try:
        while len(rows) < samples and time.monotonic() < deadline:
            t0 = receiver.getTimestamp()
            row = {"timestamp": t0, "actual_q": receiver.getActualQ(), "actual_qd": receiver.getActualQd(),
                   "actual_current": receiver.getActualCurrent(), "actual_TCP_pose": receiver.getActualTCPPose(),
                   "actual_TCP_force": receiver.getActualTCPForce(), "robot_mode": receiver.getRobotMode(),
                   "safety_mode": receiver.getSafetyMode(), "joint_mode": receiver.getJointMode()}
            if receiver.getTimestamp() == t0 and t0 != last:
                rows.append(row)
                last = t0
            time.sleep(0.0005)
        head["connected"] = receiver.isConnected()
    finally:
        receiver.disconnect()
    return head, rows


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--samples", type=int, default=250)
    p.add_argument("--timeout-s", type=float, default=30.0)
    p.add_argument("--out", default="", help="JSON lines file (default: standard output)")
    a = p.parse_args(argv)
    head, rows = read(a.host, a.samples, a.timeout_s)
    out = open(a.out, "w") if a.out else sys.stdout
    for row in rows:
        out.write(json.dumps(row) + "\n")
    stamps = [r["timestamp"] for r in rows]
    steps = sorted({round(b - x, 6) for x, b in zip(stamps, stamps[1:])})
    out.write(json.dumps({"summary": head, "ticks": len(rows), "smallest_step_s": steps[0] if steps else None}) + "\n")
    if a.out:
        out.close()


if __name__ == "__main__":
    main()
