"""Fork servers: processes that have imported the plant's or the FC's code once, and fork a
plant or an FC for ``quad-sitl up`` on request, so that a vehicle starts without ~1 s of imports
and compiled-kernel loading per process (a suite of tests starts hundreds of vehicles).

``up`` uses them when ``$QUAD_SITL_FORKSERVER`` names a directory holding a running server's
socket for the role (``fc.sock``, ``plant.sock``) and the child's environment agrees with the
server's in the variables read at start-up or import (:data:`IMPORT_ENV`); otherwise, and on
any failure to reach a server, it starts the child as a new interpreter, as without them.  A
server imports only its own role's code, as a new ``python -m gcs_tools.cli fc`` (or
``plant``) would, so the two sides stay apart in their processes as in their sources.  A forked
child is named ``quad-sitl-fc`` (``quad-sitl-plant``) in ``top`` and ``ps -e``; its command line
is its server's (``-m gcs_tools.forkserver fc DIR``).

A forked child runs ``gcs_tools.cli.main(argv)`` in a new session, with the requester's stdin,
stdout and stderr, environment and working directory.  It is not ``up``'s child: ``up`` holds a
:class:`ForkedProcess` (the ``subprocess.Popen`` calls ``up`` makes: ``pid``, ``poll``,
``wait``, ``send_signal``, ``terminate``, ``kill``, ``returncode``); the server reports its exit
status on a pipe, and the child gets SIGTERM when ``up`` goes (the write end of a pipe ``up``
holds closes: Linux's PDEATHSIG follows the parent, which is the server here).
"""
from __future__ import annotations

import argparse
import io
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

ENV = "QUAD_SITL_FORKSERVER"
ROLES = {"fc": "fc_firmware.shell.main", "plant": "plant.shell.main"}
# variables read at start-up or import (by the interpreter, numpy, numba, pymavlink, tempfile,
# simlink.runtime, plant.shell.loop): a child whose value of one differs is not a fork of a
# server; every other variable is read at run time, from the child's own environment
IMPORT_ENV = frozenset({"LANG", "LANGUAGE", "TMPDIR", "TEMP", "TMP"})
IMPORT_ENV_PREFIXES = ("PYTHON", "NUMBA_", "NPY_", "NUMPY_", "OMP_", "OPENBLAS_", "MKL_", "MAVLINK",
                       "LC_", "LD_", "QUAD_SITL_SPIN", "QUAD_SITL_RT_SPIN")
RUNTIME_ENV = frozenset({"PYTHONUNBUFFERED"})  # the child's standard streams are made for its own value
MAX_REQUEST = 1 << 20  # bytes: argv and environment as JSON
N_FDS = 5  # stdin, stdout, stderr, the requester's liveness pipe (read end), the status pipe (write end)


def _norm_path(v: str) -> str:
    seen: list[str] = []
    for p in v.split(os.pathsep):
        if p not in seen:
            seen.append(p)
    return os.pathsep.join(seen)


def env_difference(server: dict, child: dict) -> list[str]:
    """The variables (sorted) read at start-up or import whose values differ between ``server``'s
    environment and a ``child``'s (so a fork of the server would not be that child); PYTHONPATH
    is compared without repeated entries."""
    out = []
    for k in set(server) | set(child):
        if k in RUNTIME_ENV or not (k in IMPORT_ENV or k.startswith(IMPORT_ENV_PREFIXES)):
            continue
        a, b = server.get(k), child.get(k)
        if k == "PYTHONPATH" and a is not None and b is not None:
            a, b = _norm_path(a), _norm_path(b)
        if a != b:
            out.append(k)
    return sorted(out)


def proc_stat(pid: int) -> list[str]:
    """The fields of /proc/PID/stat after the command name: state, ppid, ... (``man 5 proc``,
    from its third field on; utime and stime are [11] and [12], in clock ticks)."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()


# ---------------------------------------------------------------------- the requester's side
class ForkedProcess:
    """A child forked by a server, as much of ``subprocess.Popen`` as ``up`` uses."""

    def __init__(self, pid: int, status_fd: int, live_fd: int, args: list[str]) -> None:
        self.pid, self.args, self.returncode = pid, args, None
        self._status_fd, self._live_fd = status_fd, live_fd

    def _gone(self) -> bool:
        """After the server went (no status to come): is the child gone (or a zombie)?"""
        try:
            return proc_stat(self.pid)[0] in ("Z", "X")
        except (OSError, IndexError):
            return True

    def _read_status(self) -> None:
        try:
            data = os.read(self._status_fd, 64)
        except OSError:
            data = b""
        try:
            code = int(data)
        except ValueError:  # the server went before the child did: its status is not known
            if not self._gone():
                os.close(self._status_fd)
                self._status_fd = None
                return
            code = 1
        self._finish(code)

    def _finish(self, code: int) -> None:
        for fd in (self._status_fd, self._live_fd):
            if fd is not None:
                os.close(fd)
        self._status_fd = self._live_fd = None
        self.returncode = code

    def poll(self) -> int | None:
        if self.returncode is None:
            if self._status_fd is None:
                if self._gone():
                    self._finish(1)
            elif select.select([self._status_fd], [], [], 0)[0]:
                self._read_status()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            left = None if end is None else end - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            if self._status_fd is not None:
                if select.select([self._status_fd], [], [], left)[0]:
                    self._read_status()
            else:
                time.sleep(0.02 if left is None else min(0.02, left))
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def fork(role: str, argv: list[str], env: dict, timeout: float = 5.0) -> tuple[ForkedProcess | None, str]:
    """``quad-sitl ROLE ARGV...`` with environment ``env``, forked by the server that ``env``'s
    ``$QUAD_SITL_FORKSERVER`` names, and "", or None and why not (none is named, it refuses the
    environment, it cannot be reached)."""
    directory = env.get(ENV)
    if not directory or role not in ROLES:
        return None, "no fork server"
    path = os.path.join(directory, f"{role}.sock")
    live_r = live_w = status_r = status_w = None
    try:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    except OSError as e:
        return None, str(e)
    try:
        s.settimeout(timeout)
        s.connect(path)
        live_r, live_w = os.pipe()
        status_r, status_w = os.pipe()
        msg = json.dumps({"argv": [role] + list(argv), "env": dict(env), "cwd": os.getcwd()}).encode()
        socket.send_fds(s, [msg], [0, 1, 2, live_r, status_w])
        reply = json.loads(s.recv(4096) or b"{}")
    except (OSError, ValueError) as e:
        reply = {"error": f"{path}: {e}"}
    finally:
        s.close()
        for fd in (live_r, status_w):  # the server has its copies (or none)
            if fd is not None:
                os.close(fd)
    if "pid" not in reply:
        for fd in (live_w, status_r):
            if fd is not None:
                os.close(fd)
        return None, str(reply.get("error", "no answer"))
    return ForkedProcess(int(reply["pid"]), status_r, live_w, [role] + list(argv)), ""


def serving(directory: str | None, roles=tuple(ROLES)) -> bool:
    """Whether ``directory`` holds a socket of a server of each of ``roles`` that accepts a
    connection."""
    if not directory:
        return False
    for role in roles:
        with socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET) as s:
            try:
                s.connect(os.path.join(directory, f"{role}.sock"))
            except OSError:
                return False
    return True


def popen(cmd: list[str], role: str, **kw) -> ForkedProcess | subprocess.Popen:
    """``subprocess.Popen(cmd, **kw)``, or the same command forked by a server for ``role``
    when ``kw["env"]`` names one (``cmd`` ends with the role's subcommand and its arguments;
    ``kw`` as ``up`` passes it: ``env``, ``preexec_fn``, ``start_new_session``).  A server
    named but not used is said on stderr."""
    i = cmd.index(role)
    env = kw.get("env") or dict(os.environ)
    child, why = fork(role, cmd[i + 1:], env)
    if child is not None:
        return child
    if env.get(ENV):
        print(f"quad-sitl up: {role}: fork server not used ({why}): a new process", file=sys.stderr, flush=True)
    return subprocess.Popen(cmd, **kw)


# ---------------------------------------------------------------------- the server's side
def _stdio(fd: int, unbuffered: bool) -> io.TextIOWrapper:
    """A text stream on ``fd`` as a new interpreter makes it (line-buffered on a terminal;
    written through with PYTHONUNBUFFERED)."""
    tty = os.isatty(fd)
    raw = io.FileIO(fd, "w" if fd else "r", closefd=False)
    buf = raw if unbuffered and fd else (io.BufferedWriter(raw) if fd else io.BufferedReader(raw))
    errors = "backslashreplace" if fd == 2 else "strict"
    return io.TextIOWrapper(buf, errors=errors,
                            line_buffering=tty or fd == 2, write_through=unbuffered and fd != 0)


def _child(req: dict, fds: list[int], keep_closed: list[int]) -> None:
    """In the forked child: become the requested process, run it, exit with its code."""
    code = 1
    try:
        os.setsid()
        signal.set_wakeup_fd(-1)
        for sig in (signal.SIGCHLD, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for fd in keep_closed:
            try:
                os.close(fd)
            except OSError:
                pass
        stdin, stdout, stderr, live_r, status_w = fds
        os.close(status_w)
        for src, dst in ((stdin, 0), (stdout, 1), (stderr, 2)):
            os.dup2(src, dst)
        for fd in {stdin, stdout, stderr} - {0, 1, 2}:
            os.close(fd)
        os.environ.clear()
        os.environ.update(req["env"])
        os.chdir(req["cwd"])
        unbuffered = bool(os.environ.get("PYTHONUNBUFFERED"))
        sys.stdin, sys.stdout, sys.stderr = _stdio(0, False), _stdio(1, unbuffered), _stdio(2, True)

        def watch() -> None:  # the requester (``up``) gone: stop as on PDEATHSIG
            while True:
                try:
                    if not os.read(live_r, 1):
                        break
                except InterruptedError:
                    continue
                except OSError:
                    break
            os.kill(os.getpid(), signal.SIGTERM)

        threading.Thread(target=watch, name="forkserver-owner", daemon=True).start()
        try:  # its name in top and ps -e (PR_SET_NAME, 15 bytes)
            import ctypes
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(15, f"quad-sitl-{req['argv'][0]}".encode()[:15])
        except Exception:
            pass
        from gcs_tools import cli
        sys.argv = [cli.__file__] + req["argv"]
        try:
            code = cli.main(req["argv"])
        except SystemExit as e:  # as the interpreter ends on it: a message is said, code 1
            if e.code is not None and not isinstance(e.code, int):
                print(e.code, file=sys.stderr)
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        except KeyboardInterrupt:
            code = -signal.SIGINT
    except BaseException:
        import traceback
        traceback.print_exc()
    finally:
        try:
            import atexit
            atexit._run_exitfuncs()
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            if isinstance(code, int) and code < 0:  # as a new interpreter killed by the signal would
                signal.signal(-code, signal.SIG_DFL)
                os.kill(os.getpid(), -code)
            os._exit(code if isinstance(code, int) and 0 <= code < 256 else 1)


def serve(role: str, directory: str, owner_fd: int | None = None) -> int:
    """The server for ``role``: import its code, listen on ``DIRECTORY/ROLE.sock``, fork a child
    per request and report each child's exit status; stop when ``owner_fd`` (a pipe's read end)
    closes, or on SIGTERM."""
    import importlib
    importlib.import_module("gcs_tools.cli")
    importlib.import_module(ROLES[role])
    base_env = dict(os.environ)
    path = os.path.join(directory, f"{role}.sock")
    tmp = path + f".{os.getpid()}"
    lsock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    lsock.bind(tmp)
    lsock.listen(64)
    os.replace(tmp, path)  # whoever sees the socket can connect
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    stop = {"now": False}
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the owner's Ctrl-C is the owner's to handle
    status: dict[int, int] = {}  # child pid → its status pipe's write end
    watch = [lsock, wake_r] + ([owner_fd] if owner_fd is not None else [])

    def reap() -> None:
        while status:
            try:
                pid, st = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            fd = status.pop(pid, None)
            if fd is not None:
                try:
                    os.write(fd, str(os.waitstatus_to_exitcode(st)).encode())
                except OSError:
                    pass
                os.close(fd)

    try:
        while not stop["now"]:
            try:
                ready = select.select(watch, [], [], 1.0)[0]
            except InterruptedError:
                ready = []
            if wake_r in ready:
                os.read(wake_r, 4096)
            reap()
            if owner_fd is not None and owner_fd in ready and not os.read(owner_fd, 1):
                break
            if lsock not in ready:
                continue
            conn, _ = lsock.accept()
            fds: list[int] = []
            try:
                conn.settimeout(5.0)  # a requester that connects and sends nothing does not hold the others up
                msg, fds, _, _ = socket.recv_fds(conn, MAX_REQUEST, N_FDS)
                req = json.loads(msg)
                differ = env_difference(base_env, req["env"])
                if len(fds) != N_FDS or differ:
                    conn.send(json.dumps({"error": f"environment differs: {', '.join(differ)}"
                                          if differ else "bad request"}).encode())
                    continue
                sys.stdout.flush()
                sys.stderr.flush()
                pid = os.fork()
                if pid == 0:
                    lsock.close()
                    conn.close()
                    _child(req, fds, [wake_r, wake_w, *status.values()] + ([owner_fd] if owner_fd is not None else []))
                status[pid] = fds[4]
                fds = fds[:4]
                conn.send(json.dumps({"pid": pid}).encode())
            except Exception as e:  # a bad request is refused; the server serves on
                try:
                    conn.send(json.dumps({"error": f"{type(e).__name__}: {e}"}).encode())
                except OSError:
                    pass
            finally:
                conn.close()
                for fd in fds:
                    os.close(fd)
    finally:
        try:
            os.unlink(path)
        except OSError:
            pass
        for fd in status.values():
            os.close(fd)
    return 0


class Servers:
    """Fork servers started by :func:`start`; :meth:`stop` ends them (so does this process's
    exit: each watches a pipe it holds) and removes their directory if it was made for them."""

    def __init__(self, directory: str, procs: list[subprocess.Popen], owner_w: int, own_dir: bool = False) -> None:
        self.directory, self.procs, self._owner_w, self._own_dir = directory, procs, owner_w, own_dir

    def stop(self) -> None:
        if self._owner_w is not None:
            os.close(self._owner_w)
            self._owner_w = None
        for p in self.procs:
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if self._own_dir:
            shutil.rmtree(self.directory, ignore_errors=True)


def start(directory: str | None = None, env: dict | None = None, timeout: float = 120.0,
          roles=tuple(ROLES)) -> Servers:
    """Start a server per role of ``roles`` in ``directory`` (default: a new temporary one, which
    :meth:`Servers.stop` removes) with environment ``env`` (default the one ``up`` gives its
    children, without ``$QUAD_SITL_FORKSERVER``), and wait until each listens (RuntimeError if
    one does not)."""
    from gcs_tools.launcher import child_env
    own_dir = directory is None
    if own_dir:
        directory = tempfile.mkdtemp(prefix="quad-sitl-forkserver-")
    env = {k: v for k, v in child_env().items() if k != ENV} if env is None else env
    owner_r, owner_w = os.pipe()
    procs = [subprocess.Popen([sys.executable, "-m", "gcs_tools.forkserver", role, directory,
                               "--owner-fd", str(owner_r)], env=env, pass_fds=(owner_r,),
                              stdin=subprocess.DEVNULL, start_new_session=True) for role in roles]
    os.close(owner_r)
    servers = Servers(directory, procs, owner_w, own_dir)
    deadline = time.monotonic() + timeout
    for role, p in zip(roles, procs):
        while not os.path.exists(os.path.join(directory, f"{role}.sock")):
            if p.poll() is not None or time.monotonic() > deadline:
                servers.stop()
                raise RuntimeError(f"the {role} fork server did not start (exit code {p.poll()})")
            time.sleep(0.02)
    return servers


def start_unless_serving(current: str | None, say, roles=tuple(ROLES)) -> Servers | None:
    """:func:`start` (a temporary directory of their own, the environment ``up`` gives its
    children) unless ``current`` (a ``$QUAD_SITL_FORKSERVER`` value) serves ``roles`` already;
    None then, and where they do not start, which ``say(text)`` is told: the children are then
    new processes."""
    if serving(current, roles):
        return None
    try:
        return start(roles=roles)
    except RuntimeError as e:
        say(f"{e}: new processes instead")
        return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gcs_tools.forkserver", description=__doc__.split("\n\n")[0])
    ap.add_argument("role", choices=sorted(ROLES))
    ap.add_argument("directory")
    ap.add_argument("--owner-fd", type=int, default=None, help="stop when this pipe's write end closes")
    a = ap.parse_args(argv)
    return serve(a.role, a.directory, a.owner_fd)


if __name__ == "__main__":
    sys.exit(main())
