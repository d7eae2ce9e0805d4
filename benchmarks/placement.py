"""Two-process lockstep speed under process-placement / polling variants, interleaved so that
a noisy (shared) machine hits every variant alike.  Prints the median real-time factor of each.

Run: python benchmarks/placement.py [ROUNDS] [FLIGHT_S] [VARIANT ...]
Variants: name=ENV1:VAL1,ENV2:VAL2 (e.g. pinned=QUAD_SITL_CPU:last spin=QUAD_SITL_SPIN_US:60);
"base" is always included.  A variant env GCS_CPU:N pins this (the GCS) process instead.
"""
import os
import statistics
import sys

from gcs_tools import bench


def main() -> None:
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    flight = float(sys.argv[2]) if len(sys.argv) > 2 else 60.0
    variants = {"base": {}}
    for spec in sys.argv[3:]:
        name, _, envs = spec.partition("=")
        variants[name] = dict(kv.split(":", 1) for kv in envs.split(",") if kv)
    keys = {k for v in variants.values() for k in v}
    allowed = os.sched_getaffinity(0)
    res = {n: [] for n in variants}
    for r in range(rounds):
        for name, env in variants.items():
            for k in keys:
                os.environ.pop(k, None)
            os.environ.update({k: v for k, v in env.items() if k != "GCS_CPU"})
            os.sched_setaffinity(0, {int(env["GCS_CPU"])} if "GCS_CPU" in env else allowed)
            out = bench.lockstep_rtf(flight)
            res[name].append(out["rtf"])
            print(f"round {r} {name:<12} {out['rtf']:6.2f}x  (plant running {out.get('plant_rtf_running', 0):.2f}x)",
                  flush=True)
    base = statistics.median(res["base"])
    for name, v in res.items():
        m = statistics.median(v)
        print(f"{name:<12} median {m:6.2f}x  ratio {m / base:5.2f}  runs {' '.join(f'{x:.1f}' for x in v)}")


if __name__ == "__main__":
    main()
