"""SHA-256 of a scripted 60-s flight's truth: the same seed and commands must give the same hash
before and after a change that claims not to change behaviour (a refactor, a faster shell).

Usage: ``python benchmarks/determinism_hash.py [--seed N] [--pipeline]``.  Two processes in
lockstep at max speed; HIL_STATE_QUATERNION (the plant's truth) streamed at 50 Hz of simulated
time; every field of every sample, in order, goes into the hash.  Prints the hash, the number
of samples and the final position.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from gcs_tools.client import HIL_STATE_QUATERNION_ID, launch  # noqa: E402
from fc_firmware.modes import Mode  # noqa: E402


def scripted_flight(v, rows: list) -> None:
    """Arm, take off to 10 m, OFFBOARD yaw, roll and pitch pulses, an altitude target, land."""
    def record(m) -> None:
        if m.get_type() == "HIL_STATE_QUATERNION":
            rows.append((m.time_usec, *m.attitude_quaternion, m.rollspeed, m.pitchspeed, m.yawspeed,
                         m.lat, m.lon, m.alt, m.vx, m.vy, m.vz, m.xacc, m.yacc, m.zacc))
    v.add_listener(record)
    v.set_message_interval(HIL_STATE_QUATERNION_ID, 50.0)
    v.run_until(5.0)
    v.arm_when_ready(sim_timeout_s=10.0, step_s=0.25)
    v.takeoff(10.0)
    v.run_until(15.0)
    v.send_rates_dps(0.0, 0.0, 30.0)
    v.set_mode(Mode.OFFBOARD)
    v.run_until(20.0)
    for t, (r, p) in enumerate(((15.0, 0.0), (-15.0, 0.0), (0.0, 20.0), (0.0, -20.0), (0.0, 0.0))):
        v.send_rates_dps(r, p, 0.0)
        v.run_until(20.5 + 0.5 * t)
    v.send_position_target(z=-6.0)
    v.run_until(35.0)
    v.land()
    v.run_until(60.0)
    v.pump(0.05)
    v.remove_listener(record)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--pipeline", action="store_true")
    a = ap.parse_args()
    v = launch(seed=a.seed, extra_args=["--pipeline"] if a.pipeline else [])
    rows: list = []
    try:
        scripted_flight(v, rows)
    finally:
        v.shutdown()
    h = hashlib.sha256(repr(rows).encode()).hexdigest()
    last = rows[-1] if rows else None
    print(f"{h}  samples={len(rows)}  last t={last[0] if last else None} alt_mm={last[10] if last else None}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
