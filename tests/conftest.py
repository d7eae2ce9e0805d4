import compileall
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def pytest_configure(config) -> None:
    """Before the workers start (in the controller only): byte-compile the project's packages,
    and start the fork servers the suite's vehicles are forked from (``gcs_tools.forkserver``).

    The tests run this checkout (here and in every child process, which gets it first on
    PYTHONPATH). Where PYTHONDONTWRITEBYTECODE is set (as on these VMs) each of the suite's
    child processes would otherwise compile the project modules it imports from source again
    (~0.2 s of CPU each); compileall writes only stale files. The two fork servers import the
    FC's and the plant's code once (on a clean clone their kernels take ~15 s each to compile,
    side by side, into numba's on-disk cache); each vehicle's plant and FC is then a fork of
    them, without ~1 s of imports and kernel loading a process (the suite starts ~270). The
    workers inherit ``$QUAD_SITL_FORKSERVER`` from here; a vehicle whose environment differs
    (``NUMBA_DISABLE_JIT``, ``TMPDIR``...) is started as new processes, as without the servers."""
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has done it
        return
    for pkg in ("simlink", "fc_firmware", "plant", "gcs_tools"):
        compileall.compile_dir(ROOT / pkg, quiet=1)
    from gcs_tools.pytest_plugin import start_forkservers
    start_forkservers(config)  # stopped by the plugin's pytest_unconfigure
