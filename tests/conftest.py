import compileall
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def pytest_configure(config) -> None:
    """Byte-compile the project's packages once, before the workers start: the tests run this
    checkout (here and in every child process, which gets it first on PYTHONPATH), and where
    PYTHONDONTWRITEBYTECODE is set (as on CI's machines) each of the suite's hundreds of child
    processes would otherwise compile its ~70 modules from source again (~0.2 s of CPU each).
    Only stale files are written."""
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has done it
        return
    for pkg in ("simlink", "fc_firmware", "plant", "gcs_tools"):
        compileall.compile_dir(ROOT / pkg, quiet=1)
