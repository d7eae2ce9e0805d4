"""The contract between the plant process and the flight-controller process.

Protocol constants (``simlink.protocol``), the lean MAVLink 2 codec (``simlink.codec``), UDP
link helpers and statistics (``simlink.udp``), MAVLink 2 signing (``simlink.signing``), the
process runtime (``simlink.runtime``), the shared command-line option types
(``simlink.options``), and the conventions both sides compute with: the flat-earth projection
and angle wrap (``simlink.geo``) and the frames (``simlink.frames``).  It imports only the
standard library and pymavlink.

pymavlink reads MAVLINK20 when its dialect is first imported; this is the one place that sets
it: import the dialect as ``from simlink import mavlink``.
"""
import os

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["mavlink"]
