"""The FC's per-instance state files (``params-<I>.json``, ``plans-<I>.json``): atomic writes
(temporary file, fsync, rename, fsync of the directory), the temporary files a killed save left
behind, and a corrupt file set aside as ``<name>.corrupt-N``."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path


def write_atomic(path: Path, text: str) -> None:
    """Replace ``path`` by ``text`` so that a reader (or a crash) sees the old file or the new
    one, never a torn one."""
    d = path.parent
    d.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:
        dfd = os.open(d, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def remove_stale_temps(path: Path) -> None:
    """Remove the temporary files of saves of ``path`` that were interrupted (process killed)."""
    for stale in path.parent.glob(path.name + ".*.tmp"):
        try:
            stale.unlink()
        except OSError:
            pass


def set_aside(path: Path) -> Path | None:
    """Rename a corrupt ``path`` to the first free ``<name>.corrupt-N``; where it went (None if
    it could not be moved)."""
    n = 1
    while (aside := path.with_name(f"{path.name}.corrupt-{n}")).exists():
        n += 1
    try:
        os.replace(path, aside)
    except OSError:
        return None
    return aside


def wipe(path: Path) -> bool:
    """Delete ``path``; True if there was one."""
    try:
        path.unlink()
        return True
    except FileNotFoundError:
        return False
