"""A ur_rtde program as one would write it for a real UR5: move, servo, hand-guide, record.

    python -m lab.rtde_example --host 127.0.0.1 [--rate-hz 500] [--teach-s 6] [--out guided.jsonl]

It connects RTDEControlInterface and RTDEReceiveInterface, moves to a posture with moveJ, runs a
servoJ loop at the controller's rate (a slow swing of the base joint), turns on teach mode and
records actual_q, the TCP pose and the TCP force while a person (or the virtual human) guides the
arm, then ends teach mode and records the hold. The last line is a JSON summary. Nothing in it
knows the arm is simulated: pointed at a real UR5 it does the same.
"""
import argparse
import json
import math
import sys
import time

import rtde_control
import rtde_receive

HOME = [0.4, -1.3, 2.0, -1.7, -0.8, 0.3]   # inside the paper's workspace (Table I), where guiding works


def record(receiver, seconds: float, rows: list, phase: str) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t = receiver.getTimestamp()
        row = {"phase": phase, "t": t, "q": receiver.getActualQ(), "tcp": receiver.getActualTCPPose(),
               "force": receiver.getActualTCPForce()}
        # the receiver takes packages on a thread of its own: the fields are of one tick only where
        # the timestamp read after them is still the one read before
        row["one_tick"] = receiver.getTimestamp() == t
        rows.append(row)
        time.sleep(0.01)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--rate-hz", type=float, default=500.0, help="the controller's rate: 500 (e-Series), 125 (CB3)")
    p.add_argument("--teach-s", type=float, default=6.0, help="how long teach mode stays on")
    p.add_argument("--out", default="", help="JSON lines of the recording (default: none)")
    a = p.parse_args(argv)
    control = rtde_control.RTDEControlInterface(a.host)
    receiver = rtde_receive.RTDEReceiveInterface(a.host)
    summary, rows = {}, []
    try:
        # 1. moveJ: 1.0 rad/s, 1.4 rad/s^2
        summary["moveJ"] = control.moveJ(HOME, 1.0, 1.4)
        summary["after_moveJ_q"] = receiver.getActualQ()
        # 2. servoJ: the base swings 0.1 rad and back over 2 s, one command per controller tick
        dt = 1.0 / a.rate_hz
        swing = []
        for i in range(int(2.0 / dt)):
            t_cycle = control.initPeriod()
            q = list(HOME)
            q[0] = HOME[0] + 0.1 * math.sin(math.pi * i * dt / 2.0)
            control.servoJ(q, 0.5, 0.5, dt, 0.1, 300)
            swing.append(receiver.getActualQ()[0] - HOME[0])
            control.waitPeriod(t_cycle)
        control.servoStop()
        summary["servo_dt_s"] = dt
        summary["servo_peak_rad"] = max(swing)
        # 3. teach mode: the arm follows a push (the learned hand guiding), recorded
        summary["teachMode"] = control.teachMode()
        record(receiver, a.teach_s, rows, "teach")
        summary["endTeachMode"] = control.endTeachMode()
        record(receiver, 1.5, rows, "held")
        summary["program_running"] = control.isProgramRunning()
        control.stopScript()
    finally:
        control.disconnect()
        receiver.disconnect()
    if a.out:
        with open(a.out, "w") as f:
            for row in rows:
                f.write(json.dumps(row) + "\n")
    teach = [r for r in rows if r["phase"] == "teach"]
    held = [r for r in rows if r["phase"] == "held"]
    summary["teach_travel_m"] = max(math.dist(r["tcp"][:3], teach[0]["tcp"][:3]) for r in teach) if teach else None
    summary["teach_peak_force_n"] = max(math.hypot(*r["force"][:3]) for r in teach) if teach else None
    summary["held_drift_rad"] = max(max(abs(x - y) for x, y in zip(r["q"], held[0]["q"])) for r in held) if held else None
    summary["samples"] = len(rows)
    print(json.dumps(summary))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
