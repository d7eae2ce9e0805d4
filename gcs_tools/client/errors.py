"""The errors the client raises, each carrying the vehicle's reason (its STATUSTEXTs)."""
from __future__ import annotations

from simlink import mavlink
from simlink.protocol import SIM_CLOCK


def result_name(result: int) -> str:
    """A MAV_RESULT as pymavlink names it without the prefix ('DENIED'), else the number."""
    e = mavlink.enums["MAV_RESULT"].get(result)
    return e.name.removeprefix("MAV_RESULT_") if e is not None else str(result)


def command_name(cmd: int) -> str:
    """A MAV_CMD's pymavlink name ('MAV_CMD_NAV_TAKEOFF'; 'SIM_CLOCK' for 31010), else 'command N'."""
    if cmd == SIM_CLOCK:
        return "SIM_CLOCK"
    e = mavlink.enums["MAV_CMD"].get(cmd)
    return e.name if e is not None else f"command {cmd}"


class VehicleError(RuntimeError):
    """Base class of the errors this client raises."""


class LinkTimeout(VehicleError, TimeoutError):
    """The vehicle did not answer at all (wall-clock hang guard)."""


class CommandError(VehicleError):
    """A COMMAND_LONG was refused.  ``result`` is the MAV_RESULT, ``texts`` the STATUSTEXTs."""

    def __init__(self, command: int, result: int, texts: list[str], what: str | None = None) -> None:
        self.command = command
        self.result = result
        self.texts = list(texts)
        name = what or command_name(command)
        reason = "; ".join(self.texts) if self.texts else "no reason given"
        super().__init__(f"{name}: {result_name(result)}: {reason}")

    @property
    def reason(self) -> str:
        return "; ".join(self.texts)


class CommandDenied(CommandError):
    """DENIED, FAILED, TEMPORARILY_REJECTED or CANCELLED."""


class CommandUnsupported(CommandError):
    """UNSUPPORTED."""


class ParamError(VehicleError):
    """A parameter operation failed."""


class ParamRejected(ParamError):
    """PARAM_SET answered with a different (the old) value; ``reason`` from the STATUSTEXT."""

    def __init__(self, name: str, requested: float, current: float, texts: list[str]) -> None:
        self.name = name
        self.requested = requested
        self.current = current
        self.texts = list(texts)
        reason = "; ".join(self.texts) if self.texts else "no reason given"
        super().__init__(f"PARAM_SET {name}={requested!r} rejected (value stays {current!r}): {reason}")

    @property
    def reason(self) -> str:
        return "; ".join(self.texts)


class ParamNotFound(ParamError, KeyError):
    """The vehicle did not answer for that parameter name."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""
