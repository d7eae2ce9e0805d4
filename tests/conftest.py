import compileall
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def pytest_configure(config) -> None:
    """Before the workers start (in the controller only): byte-compile the project's packages,
    and load the FC's and the plant's compiled kernels once, so that numba's on-disk cache is
    filled before the tests run.

    The tests run this checkout (here and in every child process, which gets it first on
    PYTHONPATH). Where PYTHONDONTWRITEBYTECODE is set (as on these VMs) each of the suite's
    hundreds of child processes would otherwise compile the project modules it imports (the FC
    60, the plant 26) from source again (~0.2 s of CPU each); compileall writes only stale files.
    On a clean clone the kernels take ~15 s each to compile; loaded by two processes side by side
    here, they are not compiled again by every worker and vehicle that starts while the cache is
    still empty (~1 s when it is warm)."""
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has done it
        return
    for pkg in ("simlink", "fc_firmware", "plant", "gcs_tools"):
        compileall.compile_dir(ROOT / pkg, quiet=1)
    from gcs_tools.launcher import child_env  # this checkout first on PYTHONPATH, as every child gets it
    procs = [subprocess.Popen([sys.executable, "-c", f"import {m}"], env=child_env(), cwd=ROOT)
             for m in ("fc_firmware.shell.main", "plant.shell.main")]
    for p in procs:  # a failure shows again in the tests that import it
        p.wait()
