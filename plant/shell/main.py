"""``quad-sitl plant``: the plant process from its command-line options (airframe, wind, faults,
the simulator port and the lockstep/real-time settings)."""
from __future__ import annotations

import math
import sys

from plant.shell.loop import PlantShell
from simlink import options
from simlink.protocol import sim_port
from simlink.runtime import apply_placement, run_process_loop


def _floats(opt: str, s: str, n: int) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in s.split(","))
    except ValueError:
        raise ValueError(f"{opt} {s!r}: expected {n} comma-separated numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{opt} {s!r}: expected {n} finite comma-separated numbers")
    return vals


def parse_wind(wind: str | None, turbulence: float, gusts: list[str] | None, seed: int):
    """--wind VN,VE,VD, --turbulence SIGMA, --gust T,DUR,VN,VE,VD → a plant.aero.Wind (or None)."""
    from plant.aero import Gust, Wind

    mean = _floats("--wind", wind, 3) if wind else (0.0, 0.0, 0.0)
    gs = []
    for g in gusts or ():
        t0, dur, vn, ve, vd = _floats("--gust", g, 5)
        if t0 < 0 or dur <= 0:
            raise ValueError(f"--gust {g!r}: needs T >= 0 and DUR > 0")
        gs.append(Gust(t0, dur, (vn, ve, vd)))
    if not (math.isfinite(turbulence) and turbulence >= 0.0):
        raise ValueError(f"--turbulence {turbulence!r}: must be >= 0")
    w = Wind(mean_ned=mean, turbulence_sigma=turbulence, gusts=tuple(gs), seed=seed + 7919)
    return w if w.active else None


def main(args) -> int:
    """``quad-sitl plant`` (args from gcs_tools.launcher)."""
    from plant.airframe import AirframeError, load_airframe
    from plant.faults import FaultError, parse_fault

    if (getattr(args, "count", None) or 1) > 1:
        from plant.shell.world_main import main as world_main
        return world_main(args)
    try:
        airframe = options.one_per_vehicle(args.airframe if isinstance(args.airframe, list) else
                                           [args.airframe] if args.airframe else [], 1, "--airframe")[0]
        if isinstance(args.sim_port, tuple):
            raise ValueError("--sim-port: one port for one vehicle")
        af = load_airframe(airframe) if airframe else None
        speed = options.speed(args.speed)
        home = options.home(args.home)
        wind = parse_wind(getattr(args, "wind", None), getattr(args, "turbulence", 0.0) or 0.0,
                          getattr(args, "gust", None), args.seed)
        faults = [parse_fault(f) for f in getattr(args, "fault", None) or ()]
        options.link_faults(args)
    except (AirframeError, ValueError, FaultError) as e:
        print(f"quad-sitl plant: {e}", file=sys.stderr)
        return 2
    port = args.sim_port if args.sim_port is not None else sim_port(args.instance)
    pipeline = bool(getattr(args, "pipeline", False))
    apply_placement(port, args.realtime, pipelined=pipeline)
    frame_hz = float(getattr(args, "loop_hz", None) or 500)
    from plant.sim import Plant
    plant = Plant(af, seed=args.seed, home=home, physics_hz=1000.0, wind=wind)
    for f in faults:
        plant.schedule_fault(f)
    try:
        shell = PlantShell(plant, port, bind=args.bind, speed=speed, realtime=args.realtime,
                           frame_hz=frame_hz, hold=args.hold, duration=args.duration,
                           link_loss=args.link_loss, seed=args.seed,
                           link_delay_ms=getattr(args, "link_delay", 0.0) or 0.0,
                           link_reorder=bool(getattr(args, "link_reorder", False)), pipeline=pipeline)
    except OSError as e:
        print(f"quad-sitl plant: cannot bind UDP {args.bind}:{port}: {e.strerror}", file=sys.stderr)
        return 1

    return run_process_loop(shell, "plant", args.realtime)
