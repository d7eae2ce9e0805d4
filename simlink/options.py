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
