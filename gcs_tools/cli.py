"""The ``quad-sitl`` command: one entry point with subcommands."""
from __future__ import annotations

import argparse
import json
import sys


def _cmd_trim(args: argparse.Namespace) -> int:
    from plant.airframe import AirframeError, Airframe, load_airframe
    from plant.trim import linearise

    try:
        af = load_airframe(args.airframe) if args.airframe else Airframe()
        d = linearise(af) if args.voltage is None else linearise(af, args.voltage)
    except (AirframeError, ValueError) as e:
        print(f"quad-sitl trim: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(d))
        return 0
    print(f"Hover trim at {d['voltage_v']:.2f} V battery terminal voltage")
    rows = [
        ("hover RPM", f"{d['hover_rpm']:.0f} RPM"),
        ("hover thrust per motor", f"{d['hover_thrust_n']:.3f} N"),
        ("hover torque per motor", f"{d['hover_torque_nm']:.5f} N·m"),
        ("hover motor voltage", f"{d['hover_motor_voltage_v']:.3f} V"),
        ("hover command u", f"{d['hover_command']:.4f}"),
        ("hover current, 4 motors", f"{d['hover_current_a']:.2f} A (≈ {d['endurance_min']:.1f} min)"),
        ("  with the report's K_T = 1/K_V", f"{d['hover_current_report_kt_a']:.1f} A"),
        ("full-throttle RPM / thrust", f"{d['full_throttle_rpm']:.0f} RPM / {d['full_throttle_thrust_n']:.2f} N"),
        ("thrust-to-weight", f"{d['thrust_to_weight']:.2f}"),
    ]
    for k, v in rows:
        print(f"  {k:<34} {v}")
    names = d["state_names"]
    print(f"\nLinear model about hover: x = [{', '.join(names)}], u = [{', '.join(d['input_names'])}]")
    print(f"(motor speeds are states with τ = {d['motor_lag_time_constant_s']} s)\n")
    print("Non-zero entries of A:")
    for i, row in enumerate(d["A"]):
        for j, a in enumerate(row):
            if abs(a) > 1e-6:
                print(f"  d{names[i]}/d{names[j]:<6} = {a: .6g}")
    print("Non-zero entries of B:")
    for i, row in enumerate(d["B"]):
        for j, b in enumerate(row):
            if abs(b) > 1e-6:
                print(f"  d{names[i]}/d{d['input_names'][j]:<6} = {b: .6g}")
    print("Eigenvalues of A:")
    for re, im in d["eigenvalues"]:
        print(f"  {re: .6g}{im:+.6g}j")
    return 0


# the launcher's commands: run for every vehicle (``up`` and its two children), so their parser is
# built without the other commands' modules (the client, pymavlink's utilities: ~0.3 s a process)
LAUNCHER_COMMANDS = ("plant", "fc", "up")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``quad-sitl`` parser; with ``command`` one of :data:`LAUNCHER_COMMANDS`, only the
    launcher's subcommands are registered (the same options; other commands are not known)."""
    p = argparse.ArgumentParser(prog="quad-sitl", description="MAVLink flight-controller emulator for a quadcopter")
    sub = p.add_subparsers(dest="command", required=True)
    from gcs_tools.launcher import add_subcommands  # plant, fc, up
    if command in LAUNCHER_COMMANDS:
        add_subcommands(sub)
        return p
    t = sub.add_parser("trim", help="hover trim, linearisation and eigenvalues")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.add_argument("--voltage", type=float, default=None,
                   help="battery terminal voltage (V); default plant.trim's nominal 3S voltage")
    t.add_argument("--airframe", help="airframe TOML file")
    t.set_defaults(func=_cmd_trim)
    add_subcommands(sub)
    from gcs_tools import bench, demo, gcs_cli, record_cmd, scenarios, sweep, view_cmd
    bench.add_subcommand(sub)
    demo.add_subcommand(sub)
    scenarios.add_subcommand(sub)
    sweep.add_subcommand(sub)  # sweep SCENARIO over seeds × params × wind × faults
    record_cmd.add_subcommand(sub)  # record
    view_cmd.add_subcommand(sub)  # view FILE.rrd [--web]
    gcs_cli.add_subcommand(sub)  # gcs status|arm|disarm|takeoff|land|mode|rates|param
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv[0] if argv else None).parse_args(argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
