"""Command-line option syntax shared by every quad-sitl command: each parser raises ValueError
with a message that names the option."""
from __future__ import annotations

import math
import socket

from simlink.protocol import DEFAULT_HOME, LOOPBACK

_URL_SCHEMES = ("udpin", "udp", "udpout", "tcp", "tcpin", "udpbcast", "serial")


def host_port(s: str, what: str = "address", resolve: bool = True) -> tuple[str, int]:
    """'HOST:PORT' → (host, port); the host resolved to an IPv4 address with ``resolve``."""
    host, sep, port = str(s).strip().rpartition(":")
    if not sep or not host:
        raise ValueError(f"{what} must be HOST:PORT, not {s!r}")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{what} {s!r}: port must be a number") from None
    if not 0 < p < 65536:
        raise ValueError(f"{what} {s!r}: port out of range")
    if resolve:
        try:
            host = socket.gethostbyname(host)
        except OSError:
            raise ValueError(f"{what} {s!r}: unknown host") from None
    return host, p


def link_faults(args) -> None:
    """The test-only link faults of ``up``/``plant``, ``--link-delay`` (ms) and ``--link-loss``
    (a fraction): ValueError if out of range."""
    if not 0.0 <= (getattr(args, "link_delay", 0.0) or 0.0) <= 1000.0:
        raise ValueError("--link-delay must be in [0, 1000] ms")
    if not 0.0 <= args.link_loss < 1.0:
        raise ValueError("--link-loss must be in [0, 1)")


def listen_url(s: str) -> str:
    """A place to listen for a vehicle: 'HOST:PORT', ':PORT', 'PORT' or a mavutil URL → a mavutil
    URL ('udpin:HOST:PORT'; the host defaults to 127.0.0.1; port 0 is any free port)."""
    s = str(s).strip()
    if ":" in s and s.split(":", 1)[0] in _URL_SCHEMES:
        return s
    if s.isdigit():
        return f"udpin:{LOOPBACK}:{s}"
    host, _, port = s.rpartition(":")
    if not port.isdigit() or not 0 <= int(port) < 65536:  # 0: any free port
        raise ValueError(f"{s!r}: expected HOST:PORT, :PORT, PORT or a mavutil URL")
    return f"udpin:{host or LOOPBACK}:{port}"


def speed(s: str) -> float:
    """--speed: a positive number (× real time) or 'max' (math.inf)."""
    if str(s).strip().lower() == "max":
        return math.inf
    try:
        v = float(s)
    except ValueError:
        v = math.nan
    if not (v > 0.0 and math.isfinite(v)):
        raise ValueError(f"--speed must be a positive number or 'max', not {s!r}")
    return v


def home(s: str | None) -> tuple[float, float, float]:
    """--home LAT,LON,ALT (degrees, degrees, m AMSL); empty or None: the default home."""
    if not s:
        return DEFAULT_HOME
    parts = [p.strip() for p in str(s).split(",")]
    if len(parts) != 3:
        raise ValueError(f"--home must be LAT,LON,ALT, not {s!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--home {s!r}: expected three numbers") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise ValueError(f"--home {s!r}: latitude/longitude out of range")
    return lat, lon, alt


# ---------------------------------------------------------------------- many vehicles (--count N)
def ports(s: str) -> int | tuple[int, ...]:
    """--sim-port / --gcs-port / --api-port of a command that may start many vehicles: 'P' (one
    port; with --count N the first, vehicle i on P+i) or 'P0,P1,...' (one for each vehicle).
    Raises ValueError."""
    parts = [p.strip() for p in str(s).split(",")]
    try:
        vals = tuple(int(p) for p in parts)
    except ValueError:
        raise ValueError(f"expected a port or comma-separated ports, not {s!r}") from None
    for p in vals:
        if not 0 < p < 65536:
            raise ValueError(f"port {p} out of range in {s!r}")
    return vals[0] if len(vals) == 1 else vals


def fleet_ports(spec, count: int, default, opt: str) -> list[int]:
    """The ports of ``count`` vehicles from a :func:`ports` value: None → ``default(i)`` for each
    vehicle i, P → P+i, a list → itself (it must have ``count`` entries)."""
    if spec is None:
        return [default(i) for i in range(count)]
    if isinstance(spec, int):
        if spec + count - 1 >= 65536:
            raise ValueError(f"{opt} {spec}: {count} vehicles need ports up to {spec + count - 1}")
        return [spec + i for i in range(count)]
    if len(spec) != count:
        raise ValueError(f"{opt}: {len(spec)} ports given for {count} vehicles")
    return list(spec)


def split_vehicle(value: str, count: int, opt: str) -> tuple[int | None, str]:
    """One value of a per-vehicle option: 'I:VALUE' → (I, VALUE) for vehicle I (0-based, below
    ``count``), anything else → (None, value), for every vehicle.  Raises ValueError."""
    s = str(value)
    head, sep, rest = s.partition(":")
    if not sep or not head.isdigit() or not rest:
        return None, s
    i = int(head)
    if not 0 <= i < count:
        raise ValueError(f"{opt} {s!r}: vehicle {i} does not exist (vehicles 0..{count - 1})")
    return i, rest


def per_vehicle(values, count: int, opt: str) -> list[list[str]]:
    """A repeatable per-vehicle option (``--params FILE``, ``--params 2:FILE``, ...) → for each
    of ``count`` vehicles its values: the plain ones (every vehicle) then its own, in order."""
    out: list[list[str]] = [[] for _ in range(count)]
    for v in values or ():
        i, rest = split_vehicle(v, count, opt)
        for k in (range(count) if i is None else (i,)):
            out[k].append(rest)
    return out


def one_per_vehicle(values, count: int, opt: str) -> list[str | None]:
    """A per-vehicle option that takes one value (``--airframe``, ``--params``): the vehicle's
    own ('I:FILE') if given, else the plain one, else None.  Two plain ones, or two for one
    vehicle, raise ValueError."""
    plain: list[str] = []
    own: dict[int, str] = {}
    for v in values or ():
        i, rest = split_vehicle(v, count, opt)
        if i is None:
            plain.append(rest)
        elif i in own:
            raise ValueError(f"{opt}: vehicle {i} given twice ({own[i]!r}, {rest!r})")
        else:
            own[i] = rest
    if len(plain) > 1:
        raise ValueError(f"{opt}: given twice for every vehicle ({plain[0]!r}, {plain[1]!r})")
    return [own.get(i, plain[0] if plain else None) for i in range(count)]
