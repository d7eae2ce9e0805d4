"""The live view in a browser: a Rerun web viewer served by this machine, fed during the flight.

:class:`WebViewer` runs the ``rerun`` executable that rerun-sdk installs as
``rerun --serve-web --bind ADDR --web-viewer-port PORT --port PORT+1 --server-memory-limit M``:
the viewer's page (HTML + Wasm) on PORT and its gRPC message proxy on PORT+1, both on ADDR
(127.0.0.1 unless ``--bind`` says otherwise).  The recorder streams to the proxy with a
``GrpcSink``; the proxy keeps what it received, up to M (oldest data dropped first, static
data never), so a browser that opens the page late still sees the flight from its start, and
one that goes away costs the flight nothing.  (``rr.serve_web_viewer`` in the SDK would serve
the page on every interface; the executable binds where it is told.)

:class:`LiveTap` sends the rows a :class:`gcs_tools.recording.FlightLog` gains to a stream every
``period_s`` wall seconds while the log keeps them (the scenarios and the demo write the whole
log at the end); ``quad-sitl record`` uses ``FlightLog.flush`` instead.
"""
from __future__ import annotations

import errno
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from urllib.parse import quote

DEFAULT_WEB_PORT = 9090
DEFAULT_MEMORY_LIMIT = "1GiB"
LOOPBACK = "127.0.0.1"
INSTALL_HINT = "pip install rerun-sdk puts it next to python"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")  # the colours of the server's log lines


class LiveViewError(RuntimeError):
    """The web viewer could not be started (port in use, no executable, bad limit); one line."""


def rerun_executable() -> str:
    """Path of the ``rerun`` executable: the binary that rerun-sdk ships (``rerun_cli/rerun``,
    itself, not the Python launcher in ``bin/`` that would leave it behind when stopped), else
    ``rerun`` next to this Python or on PATH."""
    try:
        import rerun_cli
        binary = os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")
        if os.access(binary, os.X_OK):
            return binary
    except ImportError:
        pass
    here = os.path.join(os.path.dirname(sys.executable), "rerun")
    if os.access(here, os.X_OK):
        return here
    import shutil
    found = shutil.which("rerun")
    if not found:
        raise LiveViewError(f"the Rerun viewer executable 'rerun' is not on PATH ({INSTALL_HINT})")
    return found


def _pdeathsig() -> None:  # in the child before exec: SIGTERM when its parent dies (Linux)
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, 15)  # PR_SET_PDEATHSIG, SIGTERM
        except Exception:
            pass


def _check_free(addr: str, port: int, what: str) -> None:
    s = socket.socket(socket.AF_INET6 if ":" in addr else socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind((addr, port))
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            raise LiveViewError(f"{what} port {port} on {addr} is already in use; choose another with "
                                f"--rerun-web PORT (the viewer takes PORT and PORT+1) or 0 for free ports") from None
        raise LiveViewError(f"cannot bind {what} port {port} on {addr}: {e.strerror or e}") from None
    finally:
        s.close()


def _free_port(addr: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in addr else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((addr, 0))
        return s.getsockname()[1]


def _listening(addr: str, port: int) -> bool:
    host = LOOPBACK if addr in ("0.0.0.0", "") else ("::1" if addr == "::" else addr)
    try:
        socket.create_connection((host, port), timeout=0.5).close()
        return True
    except OSError:
        return False


def url_host(bind: str) -> str:
    """The host name to put in a URL for a server bound to ``bind``."""
    if bind in ("0.0.0.0", "::", ""):
        return socket.gethostname()
    return f"[{bind}]" if ":" in bind else bind


class WebViewer:
    """A ``rerun --serve-web`` child process: the web viewer's page and its gRPC proxy.

    ``port`` 0: two free ports (on loopback the server's own choice, read from its log).
    :attr:`url` is the page to open (it names the proxy), :attr:`grpc_url` the proxy for a
    ``GrpcSink``.  Raises :class:`LiveViewError` when a port is taken or the server does not come
    up within ``timeout_s`` wall seconds."""

    def __init__(self, port: int = DEFAULT_WEB_PORT, bind: str = LOOPBACK,
                 memory_limit: str = DEFAULT_MEMORY_LIMIT,
                 timeout_s: float = 20.0) -> None:
        exe = rerun_executable()
        if not 0 <= port <= 65534:
            raise LiveViewError(f"--rerun-web: port {port} is not in 0..65534")
        local = bind in (LOOPBACK, "::1", "localhost")
        said = port == 0 and local  # the server binds free ports itself and says which: none can be
        # taken by another program between the choice and the bind (elsewhere the page's port goes
        # into the CORS origin, so it is chosen first)
        if said:
            web = grpc = 0
        else:
            if port == 0:
                web, grpc = _free_port(bind), _free_port(bind)
                while grpc == web:
                    grpc = _free_port(bind)
            else:
                web, grpc = port, port + 1
            _check_free(bind, web, "the web viewer's")
            _check_free(bind, grpc, "the web viewer's gRPC")
        cmd = [exe, "--serve-web", "--bind", bind, "--port", str(grpc), "--web-viewer-port", str(web),
               "--server-memory-limit", memory_limit]
        if not local:  # the page's origin is then not localhost
            cmd += ["--cors-allow-origin", f"http://*:{web}"]
        self._log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True, preexec_fn=_pdeathsig)
        deadline = time.monotonic() + timeout_s
        while True:
            if said:
                web, grpc = self._said_ports()
            if web and grpc and _listening(bind, web) and _listening(bind, grpc) and self.proc.poll() is None:
                break
            if self.proc.poll() is not None or time.monotonic() > deadline:
                why = self._tail()
                self.close()
                raise LiveViewError(f"the web viewer server did not start: {why}")
            time.sleep(0.05)
        self.bind, self.web_port, self.grpc_port, self.memory_limit = bind, web, grpc, memory_limit
        host = url_host(bind)
        self.grpc_url = f"rerun+http://{LOOPBACK if bind in ('0.0.0.0', '') else host}:{grpc}/proxy"
        self.url = f"http://{host}:{web}/?url={quote(f'rerun+http://{host}:{grpc}/proxy', safe='')}"

    def _log_text(self) -> str:
        """The server's output so far (read without moving the offset it writes at)."""
        return os.pread(self._log.fileno(), 1 << 20, 0).decode(errors="replace")

    def _said_ports(self) -> tuple[int, int]:
        """(page port, gRPC port) from the server's log lines "Hosting a web-viewer at
        http://H:P" and "Listening for gRPC connections on H:P"; 0 for one not said yet."""
        text = _ANSI.sub("", self._log_text())
        web = re.search(r"Hosting a web-viewer at https?://\S*:(\d+)", text)
        grpc = re.search(r"Listening for gRPC connections on \S*:(\d+)", text)
        return (int(web.group(1)) if web else 0), (int(grpc.group(1)) if grpc else 0)

    def _tail(self) -> str:
        if self.proc.poll() is None:
            return "no answer on its ports"
        lines = [ln.strip() for ln in _ANSI.sub("", self._log_text()).splitlines() if ln.strip()]
        errs = [ln for ln in lines if "rror" in ln or "in use" in ln] or lines[-1:]
        return f"exit code {self.proc.returncode}" + (f": {errs[-1][-300:]}" if errs else "")

    def exited(self) -> str | None:
        """None while the server runs; else how it ended (exit code, its last error line)."""
        return None if self.proc.poll() is None else self._tail()

    def banner(self) -> str:
        """What to print: the URL, and the warning when the viewer is reachable from elsewhere."""
        s = f"live view: open {self.url}  (web viewer on {self.bind}:{self.web_port}, data on port " \
            f"{self.grpc_port}, kept from the start up to {self.memory_limit})"
        if self.bind not in (LOOPBACK, "::1", "localhost"):
            s += (f"\nWARNING: the live view listens on {self.bind}: anyone who can reach ports {self.web_port} "
                  f"and {self.grpc_port} can watch the flight (there is no authentication)")
        return s

    def close(self, grace_s: float = 3.0) -> None:
        """Stop the server (SIGTERM, then SIGKILL after ``grace_s`` wall seconds)."""
        p = self.proc
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(grace_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        try:  # its session: anything it started (a launcher's child) goes with it
            os.killpg(p.pid, 15)
        except (ProcessLookupError, PermissionError):
            pass
        self._log.close()


class LiveTap:
    """A vehicle listener that sends a FlightLog's new rows to ``rec`` every ``period_s`` wall
    seconds (the log keeps them).  Call :meth:`close` at the end for the last rows."""

    def __init__(self, log, rec, period_s: float = 1.0) -> None:
        self.log, self.rec, self.period_s = log, rec, period_s
        self._next = time.monotonic() + period_s
        self.sent = 0  # rows sent so far

    def __call__(self, _msg) -> None:
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.period_s
            self.sent += self.log.send_new(self.rec)

    def close(self) -> None:
        self.sent += self.log.send_new(self.rec)
        self.rec.flush(timeout_sec=10.0)
