"""``quad-sitl record``: attach to a running vehicle as a MAVLink peer and record its flight.

    quad-sitl record [--listen HOST:PORT | --connect HOST:PORT] [--out FILE.rrd] [--rerun-spawn]
                     [--rerun-connect [URL]] [--rerun-web [PORT]] [--tlog FILE] [--duration S]

``--listen`` (default 127.0.0.1:14550, the FC's default --gcs target) binds the port and waits
for the FC's telemetry; ``--connect`` writes to the FC's GCS port (18570+I), which makes the
recorder a peer the FC answers.  The recorder asks for the streams it needs
(:meth:`MavlinkRecorder.request_streams`), logs them on the timeline ``sim`` (simulated
seconds) and sends the new rows every ``--flush`` wall seconds (0.5) with ``rr.send_columns``
to each sink: a .rrd file, a viewer it spawns, a viewer at a gRPC URL, a web viewer it serves
(``--rerun-web``, :mod:`gcs_tools.live_view`; a port in use is reported and the other sinks go on).  ``--tlog`` also writes a
standard MAVLink telemetry log (per message an 8-byte big-endian µs timestamp, then the raw
packet; received messages as pymavlink writes them, the recorder's own with the low bits 3, as
MAVProxy does).  Ctrl-C / SIGTERM / ``--duration`` (simulated seconds) stop it cleanly; at the
end it prints the messages received and lost (sequence gaps), which are also logged as an
event.  Exit 1 if no heartbeat arrives within ``--timeout`` wall seconds.

``quad-sitl up --rerun FILE`` runs this command as its third child process (see
:mod:`gcs_tools.launcher`): ``--ready-fd`` tells ``up`` the port it bound, ``--release-clock``
lets the simulation (started held) run once the streams are set.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import struct
import sys
import time
from urllib.parse import urlparse

from simlink.protocol import DEFAULT_GCS as DEFAULT_LISTEN  # the client's default, without importing it
from simlink.protocol import GCS_BIND_BASE

from gcs_tools.gcs_cli import link_url

DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"
_PREFIX = "quad-sitl record"


class RecordError(RuntimeError):
    """A problem with the options or the sinks, reported as one line."""


# ---------------------------------------------------------------------- sinks
def _viewer_on_path() -> bool:
    """The viewer executable the SDK spawns; the venv's own bin directory counts too."""
    if shutil.which("rerun"):
        return True
    here = os.path.join(os.path.dirname(sys.executable), "rerun")
    if os.access(here, os.X_OK):
        os.environ["PATH"] = os.path.dirname(here) + os.pathsep + os.environ.get("PATH", "")
        return True
    return False


def check_spawn() -> None:
    """Raise RecordError if ``--rerun-spawn`` cannot work here (no viewer, no display)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RecordError("--rerun-spawn: no display to open a Rerun viewer on (DISPLAY and WAYLAND_DISPLAY are "
                          "unset); record to a file with --rerun FILE.rrd or stream to a viewer elsewhere with "
                          "--rerun-connect URL")
    if not _viewer_on_path():
        raise RecordError("--rerun-spawn: the Rerun viewer executable 'rerun' is not on PATH "
                          "(pip install rerun-sdk puts it next to python)")


def check_viewer_url(url: str) -> None:
    """Raise RecordError unless something accepts TCP connections at the URL's host and port."""
    u = urlparse(url[len("rerun+"):] if url.startswith("rerun+") else url)
    if not u.hostname or not u.port:
        raise RecordError(f"--rerun-connect: {url!r} is not a viewer URL like {DEFAULT_VIEWER_URL}")
    try:
        socket.create_connection((u.hostname, u.port), timeout=2.0).close()
    except OSError as e:
        raise RecordError(f"--rerun-connect: no Rerun viewer at {url} ({e.strerror or e}); start one with "
                          f"'rerun' or 'rerun --serve-grpc'") from None


def open_stream(out: str | None, spawn: bool, connect_url: str | None, application_id: str = "quad-sitl",
                web=None):
    """A RecordingStream with a file, spawned-viewer, gRPC and/or web-viewer sink (``web``: a
    :class:`gcs_tools.live_view.WebViewer`) and the default blueprint."""
    import rerun as rr

    from gcs_tools.recording import default_blueprint

    rec = rr.RecordingStream(application_id)
    sinks = []
    if out:
        d = os.path.dirname(os.path.abspath(out))
        if not os.path.isdir(d):
            raise RecordError(f"--out: directory {d} does not exist")
        sinks.append(rr.FileSink(str(out)))
    if spawn:
        check_spawn()
        try:
            rec.spawn(connect=False)
        except RuntimeError as e:
            raise RecordError(f"--rerun-spawn: {str(e).strip().splitlines()[0]}") from None
        sinks.append(rr.GrpcSink(DEFAULT_VIEWER_URL))
    if connect_url:
        check_viewer_url(connect_url)
        sinks.append(rr.GrpcSink(connect_url))
    if web is not None:
        sinks.append(rr.GrpcSink(web.grpc_url))
    if not sinks:
        return None
    rec.set_sinks(*sinks, default_blueprint=default_blueprint())
    return rec


def start_web(port: int | None, bind: str, memory_limit: str, others: bool, prefix: str = _PREFIX):
    """The :class:`~gcs_tools.live_view.WebViewer` for ``--rerun-web PORT`` (None without it),
    its URL printed.  If it cannot start: with ``others`` (other sinks) the error is printed and
    None returned, so the flight is still recorded; without, RecordError."""
    if port is None:
        return None
    from gcs_tools.live_view import LiveViewError, WebViewer
    try:
        web = WebViewer(port, bind, memory_limit)
    except LiveViewError as e:
        if not others:
            raise RecordError(f"--rerun-web: {e}") from None
        print(f"{prefix}: --rerun-web: {e}; no live view, the rest is recorded as asked", file=sys.stderr,
              flush=True)
        return None
    print(f"{prefix}: {web.banner()}", file=sys.stderr, flush=True)
    return web


class Tlog:
    """A MAVLink telemetry log of one pymavlink connection, as mavutil/MAVProxy write it: per
    message an 8-byte big-endian µs wall-clock timestamp and the raw packet; received messages
    (a message hook, all senders) with the low two bits 0, the recorder's own (the encoder's
    send callback) with them 3."""

    def __init__(self, conn, path: str) -> None:
        self.conn = conn
        self.path = path
        self.f = open(path, "wb")
        self.n = 0
        conn.message_hooks.append(self._received)
        conn.mav.set_send_callback(self._sent)

    def _write(self, msg, low: int) -> None:
        f = self.f
        if f is None:
            return
        usec = (int(time.time() * 1e6) & ~3) | low
        try:
            f.write(struct.pack(">Q", usec) + bytes(msg.get_msgbuf()))
            self.n += 1
        except ValueError:  # closed meanwhile
            pass

    def _received(self, conn, msg) -> None:
        if msg.get_type() != "BAD_DATA":
            self._write(msg, 0)

    def _sent(self, msg) -> None:
        self._write(msg, 3)

    def close(self) -> None:
        f, self.f = self.f, None
        if self._received in self.conn.message_hooks:
            self.conn.message_hooks.remove(self._received)
        if f is not None:
            f.close()


# ---------------------------------------------------------------------- the command
def wait_for_vehicle(v, timeout: float, stop: dict) -> bool:
    """Wait for the autopilot's heartbeat in short steps so that a signal can interrupt it."""
    from gcs_tools.client import LinkTimeout
    deadline = time.monotonic() + timeout
    while not stop["why"]:
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        try:
            v.wait_heartbeat(min(0.5, left))
            return True
        except LinkTimeout:
            continue
    return False


def recorder_process(nice: int) -> dict:
    """Set this recording process up: SIGTERM and SIGINT stop it (the returned ``{"why": None}``
    gets the signal's name, for the loop to end on), and it runs ``nice`` steps lower (the vehicle
    first: the socket buffer carries the recorder through a busy moment)."""
    stop = {"why": None}

    def _on_signal(signum, frame):
        stop["why"] = signal.Signals(signum).name

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass
    return stop


def run(args: argparse.Namespace) -> int:
    stop = recorder_process(args.nice)
    if not (args.out or args.rerun_spawn or args.rerun_connect or args.tlog or args.rerun_web is not None):
        print(f"{_PREFIX}: nothing to write: give --out FILE.rrd, --rerun-spawn, --rerun-connect URL, "
              f"--rerun-web [PORT] or --tlog FILE", file=sys.stderr)
        return 2
    web = None
    try:
        url, desc = link_url(args.listen, args.connect)
        web = start_web(args.rerun_web, args.web_bind, args.rerun_memory_limit,
                        bool(args.out or args.rerun_spawn or args.rerun_connect or args.tlog))
        rec = open_stream(args.out, args.rerun_spawn, args.rerun_connect, web=web)
    except (RecordError, ValueError) as e:
        print(f"{_PREFIX}: {e}", file=sys.stderr)
        if web is not None:
            web.close()
        return 2
    try:
        return _record(args, url, desc, rec, stop)
    finally:
        if web is not None:
            gone = web.exited()
            if gone:
                print(f"{_PREFIX}: --rerun-web: the web viewer's server stopped before the recording ended "
                      f"({gone})", file=sys.stderr, flush=True)
            web.close()


def _record(args, url: str, desc: str, rec, stop: dict) -> int:
    from gcs_tools.client import Vehicle, VehicleError
    from gcs_tools.recorder import MavlinkRecorder

    try:
        v = Vehicle.connect(url, wait=False, signing_key=args.signing_key)
    except OSError as e:
        print(f"{_PREFIX}: cannot open {desc}: {e}", file=sys.stderr)
        return 2
    tlog = Tlog(v.conn, args.tlog) if args.tlog else None
    if args.ready_fd is not None:  # tell `quad-sitl up` which port we bound
        try:
            os.write(args.ready_fd, f"{v.local_port}\n".encode())
        finally:
            os.close(args.ready_fd)
    recorder = MavlinkRecorder()
    log = recorder.log
    last_rx = [time.monotonic()]

    def heard(_m) -> None:
        last_rx[0] = time.monotonic()

    code = 0
    try:
        if not wait_for_vehicle(v, args.timeout, stop):
            if stop["why"]:
                print(f"{_PREFIX}: {stop['why']} before a heartbeat arrived", file=sys.stderr)
                return 0
            print(f"{_PREFIX}: no heartbeat from {desc} within {args.timeout:g} s", file=sys.stderr)
            return 1
        t0 = [None]

        def gate(m) -> None:  # everything up to the end of --duration, nothing after
            if t0[0] is not None and args.duration is not None and v.sim_time_s - t0[0] > args.duration + 1e-9:
                if not stop["why"]:
                    stop["why"] = f"--duration {args.duration:g} s reached"
                return
            recorder(m)

        v.add_listener(gate)
        v.add_listener(heard)
        try:
            recorder.request_streams(v)
            if args.release_clock:
                v.run_free()
        except VehicleError as e:
            print(f"{_PREFIX}: {e}", file=sys.stderr)
            code = 1
        t0[0] = t0_ = v.sim_time_s
        if url.startswith("udpin:"):
            desc = f"{url.split(':')[1]}:{v.local_port} (listening)"
        print(f"{_PREFIX}: recording system {v.target_system} via {desc} from t = {t0_:.3f} s"
              + (f" to {args.out}" if args.out else "") + (f", tlog {args.tlog}" if args.tlog else ""),
              file=sys.stderr, flush=True)
        next_flush = time.monotonic() + args.flush
        while code == 0 and not stop["why"]:
            v.pump(0.05)
            now = time.monotonic()
            if rec is not None and now >= next_flush:
                log.flush(rec)
                next_flush = now + args.flush
            if args.idle_timeout and now - last_rx[0] > args.idle_timeout:
                stop["why"] = f"nothing heard for {args.idle_timeout:g} s"
        # what already reached the socket still counts (when `up` stops us the FC has gone)
        v.pump(0.0)
        v.pump(0.02)
    finally:
        v.close()
        if tlog is not None:
            tlog.close()
    summary = (f"received {recorder.received} messages, lost {recorder.lost} (MAVLink sequence gaps), "
               f"{recorder.missing} samples missing from the 50 Hz streams")
    log.event(recorder._t, f"recorder: {summary}", "INFO" if recorder.lost == recorder.missing == 0 else "WARN")
    if rec is not None:
        log.flush(rec)
        try:
            rec.flush(timeout_sec=10.0)
        except Exception as e:  # a viewer that went away
            print(f"{_PREFIX}: flushing the recording: {e}", file=sys.stderr)
        rec.disconnect()
    print(f"{_PREFIX}: {stop['why'] or 'stopped'}: {summary}; t = {recorder._t:.3f} s"
          + (f"; wrote {args.out}" if args.out else "") + (f" and {args.tlog}" if args.tlog else ""),
          file=sys.stderr, flush=True)
    return code


def add_options(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--listen", default=None, metavar="HOST:PORT",
                   help=f"bind here and wait for the FC's telemetry (default {DEFAULT_LISTEN})")
    g.add_argument("--connect", default=None, metavar="HOST:PORT",
                   help=f"write to the FC's GCS port ({GCS_BIND_BASE}+I) and become its peer")
    p.add_argument("--out", default=None, metavar="FILE.rrd", help="write a Rerun recording")
    p.add_argument("--rerun-spawn", action="store_true", help="open a Rerun viewer and stream to it live")
    p.add_argument("--rerun-connect", nargs="?", const=DEFAULT_VIEWER_URL, default=None, metavar="URL",
                   help=f"stream to a running Rerun viewer (default URL {DEFAULT_VIEWER_URL})")
    add_web_options(p)
    p.add_argument("--web-bind", default="127.0.0.1", metavar="ADDR",
                   help="address the --rerun-web viewer binds (default 127.0.0.1; elsewhere anyone who reaches it "
                        "can watch)")
    p.add_argument("--tlog", default=None, metavar="FILE", help="also write a MAVLink telemetry log (.tlog)")
    p.add_argument("--signing-key", default=None, metavar="FILE", help="MAVLink 2 signing key file")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S simulated seconds")
    p.add_argument("--timeout", type=float, default=30.0, metavar="S",
                   help="wall seconds to wait for the vehicle's heartbeat (default 30)")
    p.add_argument("--idle-timeout", type=float, default=10.0, metavar="S",
                   help="stop when nothing was heard for S wall seconds (default 10; 0 never)")
    p.add_argument("--flush", type=float, default=0.5, metavar="S",
                   help="send new rows to the sinks every S wall seconds (default 0.5)")
    p.add_argument("--nice", type=int, default=10, metavar="N",
                   help="lower the recorder's CPU priority by N so that it never slows the vehicle (default 10)")
    p.add_argument("--ready-fd", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--release-clock", action="store_true", help=argparse.SUPPRESS)


def add_web_options(p) -> None:
    """``--rerun-web [PORT]`` and ``--rerun-memory-limit`` (record, up, scenario, demo)."""
    from gcs_tools.live_view import DEFAULT_MEMORY_LIMIT, DEFAULT_WEB_PORT
    p.add_argument("--rerun-web", nargs="?", type=int, const=DEFAULT_WEB_PORT, default=None, metavar="PORT",
                   help=f"serve a live web viewer of the flight: the page on PORT (default {DEFAULT_WEB_PORT}), its "
                        "data on PORT+1 (0: free ports); prints the URL to open")
    p.add_argument("--rerun-memory-limit", default=DEFAULT_MEMORY_LIMIT, metavar="SIZE",
                   help="what the web viewer's server keeps for late-joining browsers, oldest dropped first "
                        f"(e.g. 512MiB or 10%%; default {DEFAULT_MEMORY_LIMIT})")


def add_subcommand(sub) -> None:
    p = sub.add_parser("record", help="attach to a running vehicle and record it (Rerun .rrd, viewer, tlog)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_options(p)
    p.set_defaults(func=run)
