"""pytest plugin: fixtures that fly a quad-sitl vehicle in lockstep at max speed.

Registered through the ``pytest11`` entry point ``quad_sitl`` when the project is installed;
otherwise load it with ``-p gcs_tools.pytest_plugin`` (or ``pytest_plugins = [...]`` in a
root conftest.py).

Fixtures
  ``vehicle``          a connected :class:`gcs_tools.client.Vehicle` on a fresh
                       ``quad-sitl up --speed max --hold`` (clock held at t = 0, the test owns
                       it: ``vehicle.run_for(5.0)``, ``vehicle.wait_until(...)``), torn down
                       after the test whatever its outcome.
  ``vehicle_factory``  ``vehicle_factory(seed=None, params=None, args=(), **launch_kw)`` → a new
                       Vehicle each call (all of them torn down after the test); ``launch_kw``
                       as :func:`gcs_tools.client.launch` (speed, hold, params_file, airframe,
                       home, link_loss, ...); ``count=N``: a list of N Vehicles in one world.
  ``fleet``            a list of N Vehicles in one world (``quad-sitl up --count N``, N = 3 or
                       ``@pytest.mark.sitl(count=N)``), 5 m apart east, system ids 1..N, each on
                       its own API link; one shared clock held at t = 0 (``fleet[0].run_for(5)``
                       runs them all), torn down after the test.

Options and marker
  ``--sitl-seed N``    default seed (0); ``--sitl-speed`` (max); ``--sitl-timeout`` startup hang
                       guard in wall seconds (60).
  ``--sitl-forkserver`` the vehicles' plants and FCs forked from two pre-imported processes
                       (:mod:`gcs_tools.forkserver`): a vehicle starts in ~0.35 s instead of
                       ~1.6 s, with ~0.3 s of CPU instead of ~2.7 s; the servers are started
                       once per run (before xdist's workers) and stopped at its end.
  ``@pytest.mark.sitl(seed=3, params={"BAT_ARM_V": 3.5}, args=["--home", "47,8,500"])``
                       per-test options for ``vehicle`` and defaults for ``vehicle_factory``.
``QUAD_SITL_LOCKSTEP=pipelined`` in the environment: every one-vehicle launch is pipelined
(``gcs_tools.client.processes.lockstep_args``).
On a failure the tail of each vehicle's ``up`` log is added to the report.
"""
from __future__ import annotations

import os
import sys

import pytest

from gcs_tools.client import Vehicle, launch

_ITEM_KEY = "_quad_sitl_vehicles"


def pytest_addoption(parser) -> None:
    g = parser.getgroup("quad-sitl")
    g.addoption("--sitl-seed", type=int, default=None, help="seed for the quad-sitl vehicle fixtures (default 0)")
    g.addoption("--sitl-speed", default=None, help="--speed for quad-sitl up (default max)")
    g.addoption("--sitl-timeout", type=float, default=None, help="startup hang guard, wall s (default 60)")
    g.addoption("--sitl-forkserver", action="store_true", default=False,
                help="fork the vehicles' plants and FCs from pre-imported processes (faster start-up)")


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "sitl(seed=None, params=None, args=(), **launch_kw): options for the "
                                       "quad-sitl vehicle / vehicle_factory fixtures")
    if _opt(config, "sitl_forkserver", False):
        start_forkservers(config)


def start_forkservers(config) -> None:
    """In the controlling process (not in an xdist worker, which inherits them): start the fork
    servers and name them in ``$QUAD_SITL_FORKSERVER`` for every ``up`` started from here on;
    none where a run around this one serves already.  On a failure, say so: the vehicles then
    start as new processes."""
    from gcs_tools import forkserver
    if hasattr(config, "workerinput") or getattr(config, "_sitl_forkservers", None) is not None:
        return
    servers = forkserver.start_unless_serving(os.environ.get(forkserver.ENV),
                                              lambda text: print(f"quad-sitl: {text}", file=sys.stderr))
    if servers is not None:
        config._sitl_forkservers = servers
        os.environ[forkserver.ENV] = servers.directory


def pytest_unconfigure(config) -> None:
    servers = getattr(config, "_sitl_forkservers", None)
    if servers is not None:
        servers.stop()
        config._sitl_forkservers = None


def _opt(config, name: str, default):
    try:
        v = config.getoption(name)
    except (ValueError, AttributeError):  # plugin registered after the command line was parsed
        v = None
    return default if v is None else v


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    vehicles = getattr(item, _ITEM_KEY, None)
    if rep.failed and vehicles:
        seen = set()
        for i, v in enumerate(vehicles):
            p = v.process
            if p is None:
                continue
            if id(p) in seen:  # the vehicles of one world share their log
                rep.sections.append((f"quad-sitl vehicle {i} state", v.state()))
                continue
            seen.add(id(p))
            state = "running" if p.alive else f"exited {p.proc.returncode}"
            rep.sections.append((f"quad-sitl vehicle {i} ({state}, log {p.log_path})", p.log_tail(40)))
            rep.sections.append((f"quad-sitl vehicle {i} state", v.state()))


class VehicleFactory:
    """Callable that launches vehicles and remembers them for the teardown."""

    def __init__(self, request, tmp_path_factory) -> None:
        self.request = request
        self.tmp = tmp_path_factory
        self.vehicles: list[Vehicle] = []
        cfg = request.config
        m = request.node.get_closest_marker("sitl")
        self.marker_kw = dict(m.kwargs) if m is not None else {}
        if m is not None and m.args:
            self.marker_kw.setdefault("seed", m.args[0])
        self.defaults = {"seed": _opt(cfg, "sitl_seed", 0), "speed": _opt(cfg, "sitl_speed", "max"),
                         "startup_timeout": _opt(cfg, "sitl_timeout", 60.0)}

    def __call__(self, seed: int | None = None, params: dict | None = None, args=(), **kw):
        opts = dict(self.defaults)
        opts.update(self.marker_kw)
        opts.pop("count", None)  # the marker's count is the fleet fixture's
        if seed is not None:
            opts["seed"] = seed
        if params is not None:
            opts["params"] = params
        extra = list(opts.pop("args", ())) + list(args) + list(kw.pop("extra_args", ()))
        opts.update(kw)
        d = self.tmp.mktemp(f"sitl{len(self.vehicles)}")
        opts.setdefault("state_dir", str(d / "state"))
        opts.setdefault("log_path", str(d / "up.log"))
        (d / "state").mkdir(exist_ok=True)
        v = launch(extra_args=extra, **opts)
        vs = v if isinstance(v, list) else [v]
        self.vehicles.extend(vs)
        item = self.request.node
        setattr(item, _ITEM_KEY, getattr(item, _ITEM_KEY, []) + vs)
        return v

    def teardown(self) -> None:
        errors = []
        for v in reversed(self.vehicles):
            try:
                v.shutdown()
            except Exception as e:  # keep tearing down the others
                errors.append(e)
        self.vehicles.clear()
        if errors:
            raise errors[0]


@pytest.fixture
def vehicle_factory(request, tmp_path_factory):
    f = VehicleFactory(request, tmp_path_factory)
    try:
        yield f
    finally:
        f.teardown()


@pytest.fixture
def vehicle(vehicle_factory) -> Vehicle:
    return vehicle_factory()


@pytest.fixture
def fleet(vehicle_factory) -> list[Vehicle]:
    return vehicle_factory(count=int(vehicle_factory.marker_kw.get("count", 3)))
