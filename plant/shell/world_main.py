"""``quad-sitl plant --count N``: the plant process of a world of N vehicles, from its options.

Per vehicle i (0-based): simulator port ``--sim-port`` P+i (or the i-th of 'P0,P1,...'; default
4560+I+i), system id 1+I+i, noise seed ``--seed`` + i, home ``--spacing`` x i metres east of
``--home``, ``--airframe I:FILE`` / ``--fault I:SPEC`` for vehicle I only (a plain FILE or SPEC:
every vehicle).  Wind, turbulence and gusts blow over the whole world (each vehicle's turbulence
seeded by its own seed)."""
from __future__ import annotations

import math
import sys

from plant.shell.main import parse_wind
from simlink import options
from simlink.protocol import sim_port, system_id
from simlink.runtime import apply_placement, run_process_loop


def main(args) -> int:
    from plant.airframe import AirframeError, load_airframe
    from plant.faults import FaultError, parse_fault
    from plant.shell.world_loop import WorldShell
    from plant.world import DEFAULT_SPACING_M, World

    n = int(args.count)
    inst = args.instance
    spacing = getattr(args, "spacing", None)
    spacing = DEFAULT_SPACING_M if spacing is None else float(spacing)
    try:
        if not (math.isfinite(spacing) and spacing >= 0.0):
            raise ValueError(f"--spacing {spacing!r}: must be a distance >= 0 m")
        if getattr(args, "pipeline", False):
            raise ValueError("--pipeline is for one vehicle (not with --count)")
        ports = options.fleet_ports(args.sim_port, n, lambda i: sim_port(inst + i), "--sim-port")
        files = options.one_per_vehicle(args.airframe, n, "--airframe")
        cache: dict = {}
        airframes = []
        for f in files:
            if f and f not in cache:
                cache[f] = load_airframe(f)
            airframes.append(cache[f] if f else None)
        speed = options.speed(args.speed)
        home = options.home(args.home)
        seeds = [args.seed + i for i in range(n)]
        winds = [parse_wind(getattr(args, "wind", None), getattr(args, "turbulence", 0.0) or 0.0,
                            getattr(args, "gust", None), s) for s in seeds]
        faults = [[parse_fault(f) for f in specs]
                  for specs in options.per_vehicle(getattr(args, "fault", None), n, "--fault")]
        options.link_faults(args)
    except (AirframeError, ValueError, FaultError) as e:
        print(f"quad-sitl plant: {e}", file=sys.stderr)
        return 2
    apply_placement(ports[0], args.realtime)
    frame_hz = float(getattr(args, "loop_hz", None) or 500)
    world = World.build(n, home, spacing, airframes=airframes, seeds=seeds, winds=winds)
    for pl, fs in zip(world.plants, faults):
        for f in fs:
            pl.schedule_fault(f)
    try:
        shell = WorldShell(world, ports, [system_id(inst + i) for i in range(n)], bind=args.bind, speed=speed,
                           realtime=args.realtime, frame_hz=frame_hz, hold=args.hold, duration=args.duration,
                           link_loss=args.link_loss, seeds=seeds,
                           link_delay_ms=getattr(args, "link_delay", 0.0) or 0.0,
                           link_reorder=bool(getattr(args, "link_reorder", False)))
    except OSError as e:
        print(f"quad-sitl plant: cannot bind UDP {args.bind} ports {', '.join(map(str, ports))}: {e.strerror}",
              file=sys.stderr)
        return 1
    return run_process_loop(shell, "plant", args.realtime)
