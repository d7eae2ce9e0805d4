"""A ground-side client for a quad-sitl vehicle (or any PX4-like autopilot) over pymavlink.

One :class:`Vehicle` per connection (``vehicle``: the link, the message pump and the state from
telemetry), with its commands and setpoints (``commands``), plans and navigation (``mission``:
upload/download/clear of the mission, fence and rally stores, start_mission, wait_mission_done,
goto, rtl), the parameter protocol (``params``) and the simulated clock (``clock``) as mixins;
:func:`launch` starts a two-process vehicle on free ports (``processes``); the errors carry the
vehicle's reason (``errors``).

Simulated time is in the caller's hands through SIM_CLOCK (COMMAND_LONG 31010):
:meth:`Vehicle.hold`, :meth:`Vehicle.run_until`, :meth:`Vehicle.run_for`,
:meth:`Vehicle.run_free`; :meth:`Vehicle.wait_until` advances a held clock in small chunks and
stops at the end of the first chunk in which the predicate held.  Time budgets are in simulated
seconds; wall-clock time-outs are only hang guards.

Units: altitude in m above home (up positive), angles in rad unless a method says ``_deg`` or
``_dps``, ``z`` in m NED (down positive) for position targets.

Errors: :class:`CommandDenied` / :class:`CommandUnsupported` (with the STATUSTEXTs that arrived
around the COMMAND_ACK), :class:`ParamRejected`, :class:`ParamNotFound`, :class:`LinkTimeout`
(no answer at all), :class:`MissionRejected` (a MISSION_ACK error, by its MAV_MISSION_RESULT
name), :class:`MissionTimeout` / :class:`MissionError` from :meth:`Vehicle.wait_mission_done`, and
:class:`TimeoutError` from :meth:`Vehicle.wait_until` with the last state in the message.
"""
from simlink import mavlink

from gcs_tools.client.errors import (CommandDenied, CommandError, CommandUnsupported, LinkTimeout, ParamError,
                                     ParamNotFound, ParamRejected, VehicleError)
from gcs_tools.client.mission import MissionError, MissionRejected, MissionTimeout, items_equal
from gcs_tools.client.params import decode_param, encode_param
from gcs_tools.client.processes import SitlProcess, free_udp_port, free_udp_ports, launch
from gcs_tools.client.vehicle import StatusText, TextJoiner, Vehicle, connect

HIL_STATE_QUATERNION_ID = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION

__all__ = [
    "Vehicle", "connect", "VehicleError", "LinkTimeout", "CommandError", "CommandDenied", "CommandUnsupported",
    "ParamError", "ParamRejected", "ParamNotFound", "StatusText", "TextJoiner", "decode_param", "encode_param",
    "HIL_STATE_QUATERNION_ID", "MissionError", "MissionRejected", "MissionTimeout", "items_equal", "launch",
    "SitlProcess", "free_udp_port", "free_udp_ports", "mavlink",
]
