"""Demo: a real-time stack (500 Hz) is commanded to a posture; print that it got there, with the
measured (PID) and the exact static torques. Run through deploy/demo_posture.sh."""
import argparse
import sys
import time

import numpy as np
import zenoh

from shared import keys
from shared.stack_client import StackClient, wait_alive
from shared.ur5.params import DEFAULT_PAYLOAD_COG_M
from shared.ur5.profiles import RobotProfile
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args

TARGET = np.array([1.0, -1.3, 2.2, -1.2, 0.4, 0.0])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sampler-id", default="demo")
    p.add_argument("--payload-kg", type=float, default=2.0)
    p.add_argument("--timeout-s", type=float, default=20.0)
    add_zenoh_args(p)
    args = p.parse_args()
    with zenoh.open(zenoh_config_from_args(args)) as s:
        wait_alive(s, keys.alive(args.sampler_id, "sim"))
        wait_alive(s, keys.alive(args.sampler_id, "pid"))
        c = StackClient(s, args.sampler_id)
        start = c.wait_state()
        payload = np.array([[args.payload_kg, *DEFAULT_PAYLOAD_COG_M]])
        c.payload(payload)
        c.target(TARGET[None])
        t0 = time.monotonic()
        print(f"commanded q = {np.round(TARGET, 3).tolist()} rad with a {args.payload_kg} kg payload "
              f"(from {np.round(start['q'][0], 3).tolist()})")
        m = c.wait_state(timeout_s=args.timeout_s, predicate=lambda m: np.abs(m["q"][0] - TARGET).max() < 1e-3
                         and np.abs(m["qd"][0]).max() < 1e-3)
        reached = m
        # Let the integrators finish carrying the load, then read the holding torques.
        m = c.wait_state(timeout_s=args.timeout_s, predicate=lambda m: m.sim_time_s > reached.sim_time_s + 1.0)
        err = np.abs(m["q"][0] - TARGET).max()
        print(f"reached in {reached.sim_time_s - start.sim_time_s:.2f} s simulated ({time.monotonic() - t0:.2f} s wall "
              f"incl. 1 s of holding), "
              f"max joint error {err * 1e3:.3f} mrad")
        static = c.static_torque(TARGET[None], payload)[0]
        # How far the measured torque may lie from the static one: the robot profile's friction band
        # and sensing errors (0.05 Nm on the ideal arm, whose J1 and J6 carry no torque here).
        prof = RobotProfile.from_json(c.robot()["profile"])
        band = np.maximum(prof.rest_band_nm(static), 0.05)
        print(f"robot profile {prof.name}")
        print("joint   measured [Nm]   static [Nm]   diff     allowed")
        for j in range(6):
            print(f"  {j + 1}   {m['tau'][0, j]:12.3f}  {static[j]:12.3f}  {m['tau'][0, j] - static[j]:+7.3f}  +-{band[j]:.3f}")
        ok = bool(np.all(np.abs(m["tau"][0] - static) <= band))
        print("OK: the arm got there and holds it" if ok else "FAILED: torques differ beyond the profile's band")
        sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
