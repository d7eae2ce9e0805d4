"""``quad-sitl fc``: the flight-controller process from its command-line options."""
from __future__ import annotations

import sys

from fc_firmware.firmware import Firmware, make_registry
from fc_firmware.params import ParamError
from fc_firmware.shell.loop import FcShell
from fc_firmware.shell.param_store import ParamFileError, ParamStore, default_state_dir, load_param_file
from fc_firmware.shell.plan_store import PlanStore
from simlink import mavlink, options
from simlink.protocol import DEFAULT_GCS, LOOPBACK, api_bind_port, api_peer_port, gcs_bind_port, sim_port, system_id
from simlink.runtime import apply_placement, run_process_loop
from simlink.signing import SigningKeyError, load_signing_key


def main(args) -> int:
    """``quad-sitl fc`` (args from gcs_tools.launcher)."""

    def err(msg: str) -> int:
        print(f"quad-sitl fc: {msg}", file=sys.stderr)
        return 2

    inst = args.instance
    sysid = system_id(inst)
    try:
        home = options.home(args.home)
        gcs = [options.host_port(x, "--gcs") for x in (args.gcs or [DEFAULT_GCS])]
        api = [options.host_port(x, "--api") for x in (args.api or [f"{LOOPBACK}:{api_peer_port(inst)}"])]
    except ValueError as e:
        return err(str(e))
    reg = make_registry()
    try:
        overrides = load_param_file(args.params, reg) if args.params else {}
    except ParamFileError as e:
        return err(str(e))
    store = ParamStore(args.state_dir or default_state_dir(), inst)
    notes: list[tuple[int, str]] = []
    if args.wipe and store.wipe():
        print(f"quad-sitl fc: stored parameters {store.path} wiped", file=sys.stderr)
    stored, problem = store.load()
    if problem:
        print(f"quad-sitl fc: {problem}", file=sys.stderr)
        notes.append((mavlink.MAV_SEVERITY_CRITICAL, "Stored params corrupt: using defaults"))
    plan_store = PlanStore(store.dir, inst)
    if args.wipe and plan_store.wipe():
        print(f"quad-sitl fc: stored plans {plan_store.path} wiped", file=sys.stderr)
    plans, problem = plan_store.load()
    if problem:
        print(f"quad-sitl fc: {problem}", file=sys.stderr)
        notes.append((mavlink.MAV_SEVERITY_CRITICAL, "Stored plans corrupt: no plans"))
    for k, v in stored.items():
        try:
            reg.set(k, v)
        except ParamError as e:
            print(f"quad-sitl fc: stored parameter ignored: {e}", file=sys.stderr)
            store.values.pop(k, None)
    try:
        reg.update(overrides)
    except ParamError as e:  # checked one by one above; a combination problem lands here
        return err(f"{args.params}: {e}")
    fw = Firmware(reg)
    for sev, text in notes:
        fw.say(sev, text)
    sim = args.sim_port if args.sim_port is not None else sim_port(inst)
    apply_placement(sim, args.realtime)
    gcs_port = args.gcs_port if args.gcs_port is not None else gcs_bind_port(inst)
    api_port = args.api_port if args.api_port is not None else api_bind_port(inst)
    try:
        shell = FcShell(fw, sysid, (args.sim_host, sim), (args.bind, gcs_port), (args.bind, api_port),
                        gcs, api, home=home, realtime=args.realtime, store=store,
                        offboard_loss_s=args.com_of_loss_t, plan_store=plan_store, plans=plans)
    except OSError as e:
        print(f"quad-sitl fc: cannot bind the GCS/API ports {args.bind}:{gcs_port}/{api_port}: {e.strerror}",
              file=sys.stderr)
        return 1
    if getattr(args, "signing_key", None):
        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyError as e:
            return err(str(e))
        shell.gcs.enable_signing(key, 1)
        shell.api.enable_signing(key, 2)
        shell.log("fc: MAVLink 2 signing on the GCS and API links: unsigned commands are refused")

    return run_process_loop(shell, "fc", args.realtime)
