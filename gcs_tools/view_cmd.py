"""``quad-sitl view FILE.rrd [--web [PORT]] [--bind ADDR]``: open a recording in Rerun's native
viewer, or serve it to a browser (the web viewer of :mod:`gcs_tools.live_view`, which prints the
URL to open) until Ctrl-C.

For the browser the recording is sent to the web viewer's server once, as a logging SDK sends a
live one (:func:`send_file`): given the file itself, ``rerun --serve-web FILE`` (0.47) keeps a CPU
busy for as long as it serves, which on a small machine is the browser's and the flights' CPU."""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

_PREFIX = "quad-sitl view"


def _native(exe: str, path: str, stop: dict) -> int:
    """The native viewer on ``path`` until it is closed, or stopped with this process."""
    p = subprocess.Popen([exe, path])
    while p.poll() is None and not stop["why"]:
        time.sleep(0.1)
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
    return p.wait() if not stop["why"] else 0


def send_file(path: str, url: str) -> None:
    """Send the recordings of the .rrd ``path`` to the Rerun gRPC server ``url``, each under its
    own application and recording id, and its blueprints (the layouts it was saved with) as the
    default blueprints of their applications (chunk by chunk as the file is read)."""
    import rerun as rr
    import rerun.chunk as rc

    reader = rc.RrdReader(path)
    streams = []
    for store in reader.recordings():
        rec = rr.RecordingStream(store.application_id, recording_id=store.recording_id, send_properties=False)
        rec.connect_grpc(url)
        rec.send_chunks(reader.stream(store=store))
        streams.append(rec)
    for store in reader.blueprints():
        # a stored blueprint goes as rerun.blueprint.Blueprint.connect sends a new one: no public
        # call takes its chunks
        import rerun_bindings as bindings
        bp = rr.RecordingStream._from_native(bindings.new_blueprint(application_id=store.application_id,
                                                                    make_default=False, make_thread_default=False))
        bp.send_chunks(reader.stream(store=store))
        bindings.connect_grpc_blueprint(url, True, True, bp.to_native())
        streams.append(bp)
    for rec in streams:
        rec.flush()


def run(args: argparse.Namespace) -> int:
    from gcs_tools.live_view import LiveViewError, WebViewer, rerun_executable

    if not os.path.isfile(args.file):
        print(f"{_PREFIX}: {args.file}: no such file", file=sys.stderr)
        return 2
    stop = {"why": None}

    def _on_signal(signum, frame):
        stop["why"] = signal.Signals(signum).name

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    try:
        if args.web is None:
            if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
                raise LiveViewError("no display to open the Rerun viewer on (DISPLAY and WAYLAND_DISPLAY are unset)")
            return _native(rerun_executable(), args.file, stop)
        web = WebViewer(args.web, args.bind, args.rerun_memory_limit)
    except LiveViewError as e:
        print(f"{_PREFIX}: {e}" + ("; serve it to a browser with --web" if args.web is None else ""), file=sys.stderr)
        return 2
    try:
        send_file(args.file, web.grpc_url)
    except (OSError, ValueError, RuntimeError) as e:  # not a recording, or unreadable
        web.close()
        print(f"{_PREFIX}: {args.file}: not a Rerun recording ({e})", file=sys.stderr)
        return 2
    print(f"{_PREFIX}: {args.file}: {web.banner().replace('live view: ', '')}; Ctrl-C stops", file=sys.stderr,
          flush=True)
    try:
        while not stop["why"] and web.proc.poll() is None:
            time.sleep(0.1)
    finally:
        code = web.proc.poll()
        web.close()
    if code is not None:
        print(f"{_PREFIX}: the web viewer server exited with code {code}", file=sys.stderr)
        return 1
    return 0


def add_subcommand(sub) -> None:
    from gcs_tools.live_view import DEFAULT_MEMORY_LIMIT, DEFAULT_WEB_PORT
    p = sub.add_parser("view", help="open a recording (.rrd) in the Rerun viewer, or serve it to a browser (--web)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE.rrd")
    p.add_argument("--web", nargs="?", type=int, const=DEFAULT_WEB_PORT, default=None, metavar="PORT",
                   help=f"serve it to a browser: the page on PORT (default {DEFAULT_WEB_PORT}), the data on PORT+1 "
                        "(0: free ports)")
    p.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                   help="address to serve on (default 127.0.0.1; elsewhere anyone who reaches it can watch)")
    p.add_argument("--rerun-memory-limit", default=DEFAULT_MEMORY_LIMIT, metavar="SIZE", help=argparse.SUPPRESS)
    p.set_defaults(func=run)
