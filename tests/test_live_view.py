"""The live view seen working, with a real browser and a real X server.

- Browser: Debian's Chromium, headless, driven by Playwright, opens the URL that
  ``quad-sitl demo --rerun-web 0`` prints, late (the flight already under way).  The check is
  the viewer's own state: the page's ``window._handle.save_recording()`` (the recording the web
  viewer holds, as RRD bytes) read back with rerun's RrdReader: the vehicle's entities, from the
  flight's start, up to the climb to 10 m.  Then the browser goes away mid-flight, which must
  cost the flight nothing.
- Native: a Rerun viewer under Xvfb (software Vulkan, Mesa llvmpipe) receives ``quad-sitl up
  --rerun-connect`` and ``--rerun-spawn``, and shows ``quad-sitl view FILE.rrd``; checked through
  the viewer's control API (``rr.Viewer.get_state``: its recording's ``sim`` timeline range,
  ``get_recording_schema``: the entities); its screenshot is the viewer's own (``take_screenshot``).
- Bad input: a port already in use (the rest of the flight is recorded); ``view --web`` serves a
  file to the browser.

Screenshots (PNG) go to $QUAD_SITL_ARTIFACTS, else to pytest's tmp directory; the path is
printed.  Without chromium or Xvfb these tests are skipped with the command that installs them;
with QUAD_SITL_REQUIRE_LIVE_VIEW=1 (CI) a missing one is a failure.
"""
from __future__ import annotations

import base64
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rc

from gcs_tools.client import free_udp_ports

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("QUAD_SITL_CHROMIUM", "/usr/bin/chromium")
INSTALL = "apt-get install -y chromium xvfb mesa-vulkan-drivers"
REQUIRED = os.environ.get("QUAD_SITL_REQUIRE_LIVE_VIEW") == "1"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
PANELS = ["/rates/roll/measured", "/attitude/roll/true", "/altitude/true", "/motors/1/rpm", "/motors/1/command",
          "/battery/voltage", "/world/vehicle"]
SAVE_JS = """() => { const u = window._handle.save_recording(); let s = '';
  for (let i = 0; i < u.length; i += 8192) s += String.fromCharCode.apply(null, u.subarray(i, i + 8192));
  return btoa(s); }"""


def _missing(*what: str) -> None:
    """Skip (or, with QUAD_SITL_REQUIRE_LIVE_VIEW=1, fail) when a tool is not installed."""
    gone = [w for w in what if not (os.access(w, os.X_OK) if os.sep in w else shutil.which(w))]
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        gone.append("playwright (pip install playwright)")
    if gone:
        msg = f"not run: {', '.join(gone)} missing; install with: {INSTALL}"
        if REQUIRED:
            pytest.fail(msg + " (QUAD_SITL_REQUIRE_LIVE_VIEW=1)")
        pytest.skip(msg)


@pytest.fixture
def artifacts(tmp_path) -> Path:
    d = Path(os.environ.get("QUAD_SITL_ARTIFACTS") or tmp_path / "artifacts")
    d.mkdir(parents=True, exist_ok=True)
    print(f"\nlive-view artefacts in {d}")
    return d


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "gcs_tools.cli", *map(str, args)]


def _up_ports(tmp_path) -> list[str]:
    gcs, api, sim, fc_gcs, fc_api = free_udp_ports(5)
    return ["--gcs", f"127.0.0.1:{gcs}", "--api", f"127.0.0.1:{api}", "--sim-port", sim, "--gcs-port", fc_gcs,
            "--api-port", fc_api, "--state-dir", tmp_path / "state", "--wipe"]


def _free_tcp() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A CLI child whose output lines are collected by a thread; stopped (SIGTERM, then SIGKILL)
    by :meth:`stop`, which the tests call in ``finally``."""

    def __init__(self, argv, env_extra: dict | None = None) -> None:
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  env=dict(_env(), **(env_extra or {})), start_new_session=True)
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def wait_line(self, needle: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for ln in list(self.lines):
                if needle in ln:
                    return ln
            if self.p.poll() is not None and not self._t.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"no line with {needle!r}; output:\n{self.text[-3000:]}")

    def wait(self, timeout: float) -> int:
        code = self.p.wait(timeout)
        self._t.join(2.0)
        return code

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(15)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()


def rrd_summary(path) -> dict[str, tuple[int, float, float, float]]:
    """Per entity on the ``sim`` timeline: (rows, first t, last t, max of its scalar or NaN)."""
    out: dict[str, list] = {}
    for ch in rc.RrdReader(str(path)).stream():
        if ch.is_static:
            continue
        b = ch.to_record_batch()
        if "sim" not in b.schema.names:
            continue
        t = b.column("sim").cast("int64").to_numpy() / 1e9
        vmax = np.nan
        if "Scalars:scalars" in b.schema.names:
            vals = [x for row in b.column("Scalars:scalars").to_pylist() for x in (row or [])]
            vmax = max(vals) if vals else np.nan
        r = out.setdefault(str(ch.entity_path), [0, np.inf, -np.inf, np.nan])
        r[0] += ch.num_rows
        r[1], r[2] = min(r[1], t.min()), max(r[2], t.max())
        r[3] = vmax if np.isnan(r[3]) else (r[3] if np.isnan(vmax) else max(r[3], vmax))
    return {k: tuple(v) for k, v in out.items()}


def _varint(b: bytes, i: int) -> tuple[int, int]:
    v = shift = 0
    while True:
        v |= (b[i] & 0x7F) << shift
        shift += 7
        i += 1
        if not b[i - 1] & 0x80:
            return v, i


def sim_range(state: bytes) -> tuple[float, float] | None:
    """(start, end) in s of the timeline ``sim`` in the web viewer's encoded GetStateResponse
    (``viewer_state()``): Timeline {name: {"sim"}, type: 2 (duration), range: {start = 1, end = 2}
    in ns}; proto3 leaves out a 0."""
    key = b"\n\x05\n\x03sim\x10\x02\x1a"
    i = state.find(key)
    if i < 0:
        return None
    n, j = _varint(state, i + len(key))
    start = end = 0
    k = j
    while k < j + n:
        tag, k = _varint(state, k)
        val, k = _varint(state, k)
        if tag == 0x08:
            start = val
        elif tag == 0x10:
            end = val
    return start / 1e9, end / 1e9


def _browser(pw):
    """Chromium at low CPU priority (a wrapper runs it under ``nice``): on a small shared machine
    its software rendering must not starve the lockstep flight it watches."""
    import tempfile
    wrapper = Path(tempfile.gettempdir()) / f"quad-sitl-chromium-nice-{os.getuid()}.sh"
    if not wrapper.exists():
        wrapper.write_text(f'#!/bin/sh\nexec nice -n 15 {CHROMIUM} "$@"\n')
        wrapper.chmod(0o755)
    return pw.chromium.launch(executable_path=str(wrapper), args=CHROMIUM_ARGS)


def viewer_recording(page, path: Path) -> dict:
    """The web viewer's own recording (save_recording) written to ``path`` and summarised;
    {} while it has none."""
    try:
        raw = base64.b64decode(page.evaluate(SAVE_JS))
    except Exception as e:  # "No active recording to save" until the first data arrives
        if "No active recording" in str(e):
            return {}
        raise
    path.write_bytes(raw)
    try:
        return rrd_summary(path)
    except ValueError as e:  # the layout came first: the recording is still on its way
        if "No recording store" in str(e):
            return {}
        raise


def wait_viewer(page, path: Path, done, timeout: float, every_s: float = 1.0) -> dict:
    """Poll the viewer's recording until ``done(summary)``; each save costs the viewer time, so
    not too often."""
    deadline = time.monotonic() + timeout
    s: dict = {}
    while time.monotonic() < deadline:
        s = viewer_recording(page, path)
        if s and done(s):
            return s
        time.sleep(every_s)
    raise AssertionError(f"the web viewer's recording never got there in {timeout:g} s: "
                         f"{ {k: v for k, v in s.items() if k in PANELS} }")


# ====================================================================== browser
def _open_viewer(pw, url: str, size=(1280, 800)):
    browser = _browser(pw)
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
    page.goto(url)
    page.wait_for_function("window._handle !== undefined", timeout=30000)
    return browser, page


def _has_panels(s: dict) -> bool:
    return all(s.get(e, (0,))[0] > 0 for e in PANELS)


def test_browser_watches_a_scenario_fly_live(tmp_path, artifacts):
    _missing(CHROMIUM)
    from playwright.sync_api import sync_playwright

    sc = Proc(_cli("scenario", "hover-short", "--speed", 1, "--out", tmp_path, "--rerun-web", 0))
    try:
        url = sc.wait_line("live view: open http://127.0.0.1:", 60).split("open ", 1)[1].split()[0]
        with sync_playwright() as pw:
            browser, page = _open_viewer(pw, url)
            first = wait_viewer(page, tmp_path / "viewer.rrd", _has_panels, timeout=40, every_s=3.0)
            # for the screenshot, the climb to 3 m if the viewer gets there within 15 s (rendering
            # in software at low priority, it can lag a loaded machine's flight by tens of seconds;
            # nothing below needs it)
            try:
                s = wait_viewer(page, tmp_path / "viewer.rrd", lambda s: s["/altitude/true"][3] > 2.5, timeout=15,
                                every_s=3.0)
            except AssertionError:
                s = viewer_recording(page, tmp_path / "viewer.rrd")
            shot = artifacts / "browser-scenario.png"
            page.screenshot(path=str(shot))
            print(f"browser screenshot {shot}: the viewer holds sim t = {s['/altitude/true'][1]:.2f}.."
                  f"{s['/altitude/true'][2]:.2f} s, altitude up to {s['/altitude/true'][3]:.2f} m")
            browser.close()
        assert sc.wait(120) == 0, sc.text[-3000:]
    finally:
        sc.stop()
    f = rrd_summary(tmp_path / "hover-short.rrd")
    for e in PANELS:
        assert s[e][0] > 0 and s[e][1] == f[e][1], (e, s[e], f[e])  # the same entities, from the same start
    assert f["/altitude/true"][3] > 2.8, f["/altitude/true"]
    # live: the viewer first had part of the flight, not all of it sent at the end
    assert first["/altitude/true"][2] < f["/altitude/true"][2] - 2.0, (first["/altitude/true"], f["/altitude/true"])


def test_up_rerun_web_a_browser_leaving_mid_flight_costs_nothing(tmp_path, artifacts):
    _missing(CHROMIUM)
    from playwright.sync_api import sync_playwright

    rrd = tmp_path / "flight.rrd"
    up = Proc(_cli("up", "--speed", 1, "--rerun", rrd, "--rerun-web", 0,
                   "--rerun-memory-limit", "64MiB", *_up_ports(tmp_path)))
    try:
        line = up.wait_line("live view: open http://127.0.0.1:", 60)
        assert "kept from the start up to 64MiB" in line, line
        url = line.split("open ", 1)[1].split()[0]
        web_port, grpc_port = int(url.split(":")[2].split("/")[0]), int(line.split("data on port ")[1].split(",")[0])
        up.wait_line("quad-sitl record: recording system", 60)
        time.sleep(3.0)  # the browser joins late: the flight is 3 s in (speed 1)
        with sync_playwright() as pw:
            browser = _browser(pw)
            page = browser.new_page(viewport={"width": 1024, "height": 640})
            streams = []
            page.on("request", lambda r: streams.append(r.url) if f":{grpc_port}/" in r.url else None)
            try:
                page.goto(url)
                page.wait_for_function("window._handle !== undefined", timeout=30000)
            except Exception as e:  # the page did not load: what the flight's processes said
                raise AssertionError(f"{e}\nquad-sitl up's output:\n{up.text[-4000:]}") from None
            # the viewer's own state (GetStateResponse): the flight's recording, its timeline sim
            deadline = time.monotonic() + 45
            rng = None
            while time.monotonic() < deadline:
                state = bytes(page.evaluate("() => Array.from(window._handle.viewer_state())"))
                rng = sim_range(state) if b"app_id=quad-sitl" in state else None
                if rng and rng[1] >= 1.0:
                    break
                page.wait_for_timeout(500)
            assert rng and rng[1] >= 1.0, state
            assert rng[0] < 0.1, f"the late browser does not see the start: sim {rng}"
            assert any("ReadMessages" in u for u in streams), f"the viewer never asked the proxy for data: {streams}"
            page.screenshot(path=str(artifacts / "browser-up.png"))
            assert up.p.poll() is None, "the flight ended before the browser left: not mid-flight"
            browser.close()  # gone mid-flight, its data stream open
        time.sleep(2.0)
        up.p.send_signal(signal.SIGINT)  # Ctrl-C: the flight ends
        assert up.wait(60) == 0, up.text[-3000:]
    finally:
        up.stop()
    summary = up.wait_line("quad-sitl record: SIGTERM: received", 1)
    assert "lost 0 " in summary and " 0 samples missing" in summary, summary
    t_end = float(summary.split("; t = ")[1].split()[0])
    f = rrd_summary(rrd)
    assert t_end > 4.0 and f["/altitude/true"][2] >= t_end - 0.04, (t_end, f["/altitude/true"])
    assert f["/altitude/true"][0] >= 0.98 * 50 * t_end, (t_end, f["/altitude/true"])
    for port in (web_port, grpc_port):  # the viewer's server went with the flight
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()


def test_view_web_serves_a_recording_to_the_browser(tmp_path, artifacts):
    _missing(CHROMIUM)
    from playwright.sync_api import sync_playwright

    from gcs_tools.recording import FlightLog
    log = FlightLog()
    for i in range(500):
        log.scalar("/altitude/true", i * 0.02, 0.01 * i)
    log.event(0.0, "armed")
    log.write(str(tmp_path / "f.rrd"))
    view = Proc(_cli("view", tmp_path / "f.rrd", "--web", 0))
    try:
        url = view.wait_line("open http://127.0.0.1:", 30).split("open ", 1)[1].split()[0]
        with sync_playwright() as pw:
            browser, page = _open_viewer(pw, url, (1024, 640))
            s = wait_viewer(page, tmp_path / "viewer.rrd", lambda s: s.get("/altitude/true", (0,))[0] >= 500, 40)
            page.screenshot(path=str(artifacts / "browser-view.png"))
            browser.close()
        assert abs(s["/altitude/true"][2] - 9.98) < 1e-6 and abs(s["/altitude/true"][3] - 4.99) < 1e-6, s
        # serving a recording nobody watches takes no CPU (given the file, the server spins one)
        c0 = _children_cpu_s(view.p.pid)
        time.sleep(2.0)
        used = _children_cpu_s(view.p.pid) - c0
        assert used < 0.2, f"the web viewer's server used {used:.2f} s of CPU in 2 s, serving nobody"
    finally:
        view.stop()
    assert view.p.returncode == 0, view.text


def _children_cpu_s(pid: int) -> float:
    """CPU time (user + system, s) of the child processes of ``pid`` so far."""
    import psutil
    return sum(sum(c.cpu_times()[:2]) for c in psutil.Process(pid).children())


def test_view_web_of_a_file_that_is_no_recording_is_a_clear_error(tmp_path):
    bad = tmp_path / "notes.rrd"
    bad.write_text("not a recording\n")
    view = Proc(_cli("view", bad, "--web", 0))
    assert view.wait(30) == 2, view.text
    assert "notes.rrd: not a Rerun recording" in view.text, view.text


# ====================================================================== native viewer under Xvfb
def _xvfb(tmp_path):
    for n in range(90, 140):
        if not os.path.exists(f"/tmp/.X11-unix/X{n}") and not os.path.exists(f"/tmp/.X{n}-lock"):
            p = subprocess.Popen(["Xvfb", f":{n}", "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                                 stdout=subprocess.DEVNULL, stderr=open(tmp_path / "xvfb.log", "w"))
            for _ in range(100):
                if os.path.exists(f"/tmp/.X11-unix/X{n}"):
                    return p, f":{n}"
                if p.poll() is not None:
                    break
                time.sleep(0.05)
            p.kill()
            p.wait()
    raise AssertionError("no free X display for Xvfb")


def test_native_viewer_under_xvfb_receives_the_live_stream(tmp_path, artifacts):
    _missing("Xvfb")
    import rerun as rr

    from gcs_tools.live_view import rerun_executable
    xvfb, display = _xvfb(tmp_path)
    port = _free_tcp()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    env = dict(os.environ, DISPLAY=display, WGPU_BACKEND="vulkan")
    viewer = subprocess.Popen([rerun_executable(), "--port", str(port), "--memory-limit", "500MiB"], env=env,
                              stdout=open(tmp_path / "viewer.log", "w"), stderr=subprocess.STDOUT,
                              start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                assert viewer.poll() is None and time.monotonic() < deadline, (tmp_path / "viewer.log").read_text()
                time.sleep(0.1)
        rrd = tmp_path / "flight.rrd"
        r = subprocess.run(_cli("up", "--speed", 2, "--duration", 4, "--rerun", rrd, "--rerun-connect", url,
                                *_up_ports(tmp_path)), capture_output=True, text=True, timeout=90, env=_env())
        assert r.returncode == 0, r.stderr[-3000:]
        v = rr.Viewer.connect(url)
        deadline = time.monotonic() + 30
        while True:
            st = v.get_state()
            sims = [tl for rec in st.recordings for tl in rec.timelines if tl.name == "sim" and tl.end is not None]
            if sims and sims[0].end >= 3.9e9 or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        assert sims and sims[0].start <= 0.02e9 and sims[0].end >= 3.9e9, st
        schema = v.get_recording_schema(paths_only=True)
        paths = {str(e.entity_path) for e in schema.entities}
        assert set(PANELS) <= paths, sorted(paths)
        shot = artifacts / "native-viewer.png"
        shot.write_bytes(v.take_screenshot())  # what the viewer paints in its window
        # (xwd/import of the Xvfb screen show this Vulkan window black under Mesa's llvmpipe: the
        # picture is the viewer's own, of what it paints in its window)
        print(f"native viewer screenshot {shot}; sim timeline {sims[0].start / 1e9:.2f}..{sims[0].end / 1e9:.2f} s")
        assert shot.stat().st_size > 10_000
        _spawned_viewer_receives_the_flight(tmp_path, artifacts, display)
    finally:
        for p in (viewer, xvfb):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def _viewer_pids(port: int) -> list[int]:
    import psutil
    return sorted({c.pid for c in psutil.net_connections("tcp") if c.laddr and c.laddr.port == port
                   and c.status == psutil.CONN_LISTEN and c.pid})


def _spawned_viewer_receives_the_flight(tmp_path, artifacts, display) -> None:
    """``up --rerun-spawn``: the recorder spawns the native viewer (on Rerun's port 9876) on the
    Xvfb display and streams to it; the viewer is stopped by its pid afterwards."""
    import psutil
    import rerun as rr

    from gcs_tools.record_cmd import DEFAULT_VIEWER_URL
    if _viewer_pids(9876):
        pytest.skip("not run: port 9876 (the viewer --rerun-spawn opens) is taken by another program")
    env = dict(_env(), DISPLAY=display)
    try:
        with open(tmp_path / "spawn.log", "w+") as out:  # not a pipe: the viewer outlives `up` and holds it
            code = subprocess.call(_cli("up", "--speed", 2, "--duration", 3, "--rerun-spawn", *_up_ports(tmp_path)),
                                   stdout=out, stderr=subprocess.STDOUT, timeout=90, env=env)
        assert code == 0, (tmp_path / "spawn.log").read_text()[-3000:]
        v = rr.Viewer.connect(DEFAULT_VIEWER_URL)
        deadline = time.monotonic() + 30
        while True:
            st = v.get_state()
            sims = [tl for rec in st.recordings for tl in rec.timelines if tl.name == "sim" and tl.end is not None]
            if sims and sims[0].end >= 2.9e9 or time.monotonic() > deadline:
                break
            time.sleep(0.5)
        assert sims and sims[0].end >= 2.9e9, st
        (artifacts / "native-spawned.png").write_bytes(v.take_screenshot())
    finally:
        for pid in _viewer_pids(9876):  # the viewer this test's recorder spawned
            try:
                psutil.Process(pid).terminate()
                psutil.Process(pid).wait(5)
            except psutil.Error:
                pass
    # quad-sitl view FILE.rrd: the native viewer (its server on 9876 too) shows the file
    view = Proc(_cli("view", tmp_path / "flight.rrd"), env_extra={"DISPLAY": display})
    try:
        deadline = time.monotonic() + 30
        sims = []
        while time.monotonic() < deadline and not sims:
            try:
                st = rr.Viewer.connect(DEFAULT_VIEWER_URL).get_state()
                sims = [tl for rec in st.recordings for tl in rec.timelines if tl.name == "sim" and tl.end]
            except Exception:  # not up yet
                pass
            time.sleep(0.5)
        assert sims and sims[0].end >= 3.9e9, (sims, view.text[-2000:])
    finally:
        view.stop()
    assert view.p.returncode == 0 and not _viewer_pids(9876), view.text[-2000:]


# ====================================================================== bad input
def test_web_port_in_use_is_a_clear_error_and_the_flight_is_still_recorded(tmp_path):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    try:
        rrd = tmp_path / "flight.rrd"
        r = subprocess.run(_cli("up", "--speed", "max", "--duration", 3, "--rerun", rrd, "--rerun-web", port,
                                *_up_ports(tmp_path)), capture_output=True, text=True, timeout=90, env=_env())
        assert r.returncode == 0, r.stderr[-3000:]
        assert f"port {port} on 127.0.0.1 is already in use" in r.stderr, r.stderr[-3000:]
        assert "no live view, the rest is recorded as asked" in r.stderr
        s = rrd_summary(rrd)
        assert s["/altitude/true"][0] >= 0.95 * 50 * 3 and s["/altitude/true"][2] >= 2.98, s["/altitude/true"]
        # the web view the only sink: nothing to record, so a clear error and exit 2
        r = subprocess.run(_cli("record", "--listen", "udpin:127.0.0.1:0", "--rerun-web", port, "--timeout", 1),
                           capture_output=True, text=True, timeout=30, env=_env())
        assert r.returncode == 2 and f"port {port} on 127.0.0.1 is already in use" in r.stderr, r.stderr
        r = subprocess.run(_cli("up", "--duration", 1, "--rerun-web", port, *_up_ports(tmp_path)),
                           capture_output=True, text=True, timeout=60, env=_env())
        assert r.returncode == 1 and f"port {port} on 127.0.0.1 is already in use" in r.stderr, r.stderr
        assert "the recorder" in r.stderr and "exited with code 2; not starting the vehicle" in r.stderr, r.stderr
    finally:
        taken.close()


def test_web_viewer_ports_memory_limit_and_exposure_warning():
    import psutil

    from gcs_tools.cli import build_parser
    from gcs_tools.live_view import WebViewer
    for argv in (["up"], ["record"], ["scenario", "hover-short"], ["demo"]):
        assert build_parser().parse_args(argv + ["--rerun-web"]).rerun_web == 9090, argv
    while True:  # a port P with P+1 free too
        port = _free_tcp()
        try:
            with socket.socket() as s:
                s.bind(("127.0.0.1", port + 1))
            break
        except OSError:
            continue
    w = WebViewer(port, memory_limit="32MiB")
    try:
        assert (w.web_port, w.grpc_port) == (port, port + 1)
        assert w.url.startswith(f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{port + 1}%2Fproxy")
        proc = psutil.Process(w.proc.pid)
        assert "--server-memory-limit 32MiB" in " ".join(proc.cmdline())
        listening = {(c.laddr.ip, c.laddr.port) for c in proc.net_connections("tcp") if c.status == psutil.CONN_LISTEN}
        assert listening == {("127.0.0.1", port), ("127.0.0.1", port + 1)}, listening
        assert "WARNING" not in w.banner()
    finally:
        w.close()
    assert w.proc.poll() is not None
    w = WebViewer(0, bind="127.0.0.2")  # any address but 127.0.0.1 warns (this one is still loopback)
    try:
        assert "WARNING: the live view listens on 127.0.0.2: anyone who can reach ports" in w.banner()
        assert w.url.startswith("http://127.0.0.2:"), w.url
        assert "--cors-allow-origin" in psutil.Process(w.proc.pid).cmdline()  # the page's origin is not localhost
    finally:
        w.close()


def test_up_bind_serves_the_live_view_on_that_address_with_the_warning(tmp_path):
    r = subprocess.run(_cli("up", "--bind", "127.0.0.2", "--speed", "max", "--duration", 1, "--rerun-web", 0,
                            *_up_ports(tmp_path)), capture_output=True, text=True, timeout=90, env=_env())
    assert r.returncode == 0, r.stderr[-3000:]
    assert "live view: open http://127.0.0.2:" in r.stderr and "%2F%2F127.0.0.2%3A" in r.stderr, r.stderr[-3000:]
    assert "WARNING: the live view listens on 127.0.0.2: anyone who can reach ports" in r.stderr, r.stderr[-3000:]


def test_record_says_when_the_web_viewers_server_stopped_during_the_recording():
    import psutil

    rec = Proc(_cli("record", "--listen", "udpin:127.0.0.1:0", "--rerun-web", 0, "--idle-timeout", 0,
                    "--timeout", 60))
    try:
        rec.wait_line("live view: open http://127.0.0.1:", 30)
        servers = [c for c in psutil.Process(rec.p.pid).children() if "--serve-web" in c.cmdline()]
        assert len(servers) == 1, servers
        deadline = time.monotonic() + 20
        while not any(c.status == psutil.CONN_ESTABLISHED for c in servers[0].net_connections("tcp")):
            assert time.monotonic() < deadline, "the recorder never connected to the web viewer's server"
            time.sleep(0.05)  # killed once the recording streams to it (mid-flight, as it would go)
        servers[0].kill()
        deadline = time.monotonic() + 10
        while servers[0].is_running() and servers[0].status() != psutil.STATUS_ZOMBIE:  # its parent reaps it
            assert time.monotonic() < deadline, "the server outlived SIGKILL"
            time.sleep(0.05)
        rec.p.send_signal(signal.SIGINT)
        rec.wait(30)
    finally:
        rec.stop()
    assert "--rerun-web: the web viewer's server stopped before the recording ended (exit code -9" in rec.text, \
        rec.text


def test_free_ports_on_loopback_are_the_servers_own_choice(monkeypatch):
    """Port 0 on loopback: no port is picked before the server binds (another program could take
    it in between: then the page would be refused later), the server's own are read from its log."""
    import psutil

    from gcs_tools import live_view
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    real, first = live_view._free_port, [taken.getsockname()[1]]  # "free" a moment ago, taken since
    monkeypatch.setattr(live_view, "_free_port", lambda addr: first.pop() if first else real(addr))
    w = live_view.WebViewer(0)
    try:
        proc = psutil.Process(w.proc.pid)
        listening = {c.laddr.port for c in proc.net_connections("tcp") if c.status == psutil.CONN_LISTEN}
        assert listening == {w.web_port, w.grpc_port} and taken.getsockname()[1] not in listening, listening
        assert f"127.0.0.1:{w.web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{w.grpc_port}%2Fproxy" in w.url
    finally:
        w.close()
        taken.close()
