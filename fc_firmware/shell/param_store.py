"""Parameters of the FC process: ``--params`` override files (TOML or text, checked against
the firmware's definitions) and the per-instance store ``<state-dir>/params-<I>.json`` of the
values set over MAVLink (atomic writes: temporary file, fsync, rename)."""
from __future__ import annotations

import json
import os
from pathlib import Path

from fc_firmware.firmware import make_registry
from fc_firmware.params import ParamError, ParamRegistry
from fc_firmware.shell.state_files import remove_stale_temps, set_aside, wipe, write_atomic


class ParamFileError(ValueError):
    """A bad --params file: the message names the file and the line or key."""


def load_param_file(path: str | os.PathLike, reg: ParamRegistry | None = None) -> dict[str, float]:
    """Read a parameter-override file: TOML (``NAME = value``, top level or under ``[params]``)
    or text lines ``NAME VALUE`` (also QGC's ``sysid compid NAME VALUE type``; ``#`` comments).
    Every name and value is checked against the firmware's definitions."""
    p = Path(path)
    reg = reg if reg is not None else make_registry()
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ParamFileError(f"{p}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    out: dict[str, float] = {}
    where: dict[str, str] = {}
    if p.suffix.lower() == ".toml":
        try:
            import tomllib
        except ModuleNotFoundError:  # Python < 3.11
            import tomli as tomllib  # type: ignore
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ParamFileError(f"{p}: {e}") from None
        if isinstance(data.get("params"), dict) and len(data) == 1:
            data = data["params"]
        for k, v in data.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ParamFileError(f"{p}: key {k}: value must be a number, not {v!r}")
            out[k] = float(v)
            where[k] = f"key {k}"
    else:
        for n, line in enumerate(text.splitlines(), 1):
            s = line.split("#", 1)[0].strip()
            if not s:
                continue
            f = s.replace(",", " ").replace("=", " ").split()
            if len(f) == 5:  # QGC .params: vehicle component name value type
                f = f[2:4]
            if len(f) != 2:
                raise ParamFileError(f"{p}:{n}: expected 'NAME VALUE', got {line.strip()!r}")
            try:
                out[f[0]] = float(f[1])
            except ValueError:
                raise ParamFileError(f"{p}:{n}: {f[0]}: {f[1]!r} is not a number") from None
            where[f[0]] = f"line {n}"
    for k, v in out.items():
        try:
            reg.definition(k).check(v)
        except ParamError as e:
            raise ParamFileError(f"{p}: {where[k]}: {e}") from None
    return out


class ParamStore:
    """The persisted parameter values of one instance (JSON, atomic writes)."""

    def __init__(self, state_dir: str | os.PathLike, instance: int) -> None:
        self.dir = Path(state_dir)
        self.path = self.dir / f"params-{instance}.json"
        self.values: dict[str, float] = {}

    def wipe(self) -> bool:
        return wipe(self.path)

    def load(self) -> tuple[dict[str, float], str | None]:
        """Returns (values, problem): a corrupt file is renamed aside and problem says so.
        Temporary files of saves that were interrupted (the process killed) are removed."""
        remove_stale_temps(self.path)
        if not self.path.exists():
            return {}, None
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            vals = data["params"] if isinstance(data, dict) and "params" in data else data
            if not isinstance(vals, dict) or not all(isinstance(k, str) and isinstance(v, (int, float))
                                                     and not isinstance(v, bool) for k, v in vals.items()):
                raise ValueError("not a table of numbers")
        except (OSError, ValueError, UnicodeDecodeError) as e:
            aside = set_aside(self.path)
            return {}, f"stored parameters {self.path} unreadable ({e}); moved to {aside}; using defaults"
        self.values = {k: float(v) for k, v in vals.items()}
        return dict(self.values), None

    def set(self, name: str, value: float, default: float) -> None:
        if value == default:
            self.values.pop(name, None)
        else:
            self.values[name] = value
        self.save()

    def save(self) -> None:
        data = json.dumps({"version": 1, "params": dict(sorted(self.values.items()))}, indent=1)
        write_atomic(self.path, data)


def default_state_dir() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "quad-sitl"


# ====================================================================== the process
