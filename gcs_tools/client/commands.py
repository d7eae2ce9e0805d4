"""Commands and setpoints from the ground: COMMAND_LONG with its COMMAND_ACK (arm, takeoff,
land, modes, message intervals, fault injection) and the OFFBOARD setpoints the vehicle's
keep-alive thread re-sends.  Angles in rad (``_deg``/``_dps`` methods in degrees), body rates
FRD, positions and velocities NED (m, m/s), altitude above home up positive."""
from __future__ import annotations

import math
from typing import Callable

from fc_firmware.modes import MODE_NAMES, PX4_AUTO_SUB, PX4_MAIN, Mode, mode_from_name, px4_custom_mode
from plant.rigid_body import euler_to_quat
from simlink import mavlink
from simlink.protocol import FAULT_KINDS, FORCE_MAGIC, LINK_DATAGRAM, SIM_FAULT

from gcs_tools.client.errors import CommandDenied, CommandUnsupported, LinkTimeout, command_name

NAN = float("nan")
CLIENT_DATAGRAM = 32768  # bytes: what this client asks a quad-sitl FC to coalesce its telemetry up to (it reads 64 KiB)
_ATT_RATES_ONLY = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_ATT_ANGLES_ONLY = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                    | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
_ATT_NO_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_POS_IGNORE_ALL = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


class CommandsMixin:
    """Vehicle methods that command it; every refusal raises with the vehicle's reason."""

    # ------------------------------------------------------------------ COMMAND_LONG
    def command_long(self, command: int, p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0,
                     p5: float = 0, p6: float = 0, p7: float = 0, *, timeout: float | None = None,
                     retries: int | None = None, accept_in_progress: bool = True, what: str | None = None):
        """Send COMMAND_LONG and wait (``timeout`` wall s per try) for its COMMAND_ACK; returns it.

        Raises :class:`CommandDenied` / :class:`CommandUnsupported` with the STATUSTEXTs that
        arrived around the ack, :class:`LinkTimeout` if no ack came after ``retries`` sends.
        """
        ts, tc = self._tgt()
        timeout = self.ack_timeout if timeout is None else timeout
        retries = self.retries if retries is None else retries
        n_text0 = len(self.statustexts)
        ack = None
        for attempt in range(max(1, retries)):
            self._send(mavlink.MAVLink_command_long_message(ts, tc, command, attempt, p1, p2, p3, p4, p5, p6, p7))
            ack = self.pump(timeout, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
            if ack is not None:
                break
        if ack is None:
            raise LinkTimeout(f"{what or command_name(command)}: no COMMAND_ACK after {retries} tries "
                              f"({self.state()}){self._log_note()}")
        res = ack.result
        if res == mavlink.MAV_RESULT_ACCEPTED or (res == mavlink.MAV_RESULT_IN_PROGRESS and accept_in_progress):
            return ack
        texts = self._collect_texts(n_text0)
        cls = CommandUnsupported if res == mavlink.MAV_RESULT_UNSUPPORTED else CommandDenied
        raise cls(command, res, texts, what)

    def _collect_texts(self, since: int, wait: float = 0.5) -> list[str]:
        """STATUSTEXTs since index ``since``; waits up to ``wait`` wall s for one if none yet."""
        if len(self.statustexts) > since:
            self.pump(0.02)
        else:
            self.pump(wait, until=lambda m: m.get_type() == "STATUSTEXT")
            self.pump(0.02)
        return self.texts(since)

    def arm(self, force: bool = False):
        """ARM (``force``: skip the pre-arm checks, PX4's magic 21196).  Raises CommandDenied with the reason."""
        ack = self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_MAGIC if force else 0, what="ARM")
        self.armed = True
        return ack

    def disarm(self, force: bool = False):
        """DISARM (``force``: also in the air); stops the offboard setpoints."""
        ack = self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_MAGIC if force else 0, what="DISARM")
        self.armed = False
        self.clear_setpoints()
        return ack

    def arm_when_ready(self, sim_timeout_s: float = 15.0, step_s: float = 0.5, force: bool = False):
        """Try to arm every ``step_s`` simulated seconds until it is accepted.

        With the clock held the attempts happen at exact simulated times (deterministic).
        Raises the last :class:`CommandDenied` once ``sim_timeout_s`` has passed.
        """
        t_end = self.sim_time_s + sim_timeout_s
        while True:
            try:
                return self.arm(force=force)
            except CommandDenied as e:
                if self.sim_time_s + 1e-9 >= t_end:
                    raise CommandDenied(e.command, e.result, e.texts,
                                        f"ARM (not ready after {sim_timeout_s:g} s simulated)") from None
                self._advance(min(step_s, t_end - self.sim_time_s))

    def set_mode(self, mode: Mode | str | int):
        """DO_SET_MODE with PX4 custom mode.  ``mode``: a Mode, a name ('OFFBOARD', 'AUTO.LAND',
        'hold', ...) or a raw PX4 custom_mode int.  For OFFBOARD the active setpoint is sent first."""
        m = self._resolve_mode(mode)
        cm = px4_custom_mode(m) if isinstance(m, Mode) else int(m)
        main, sub = (cm >> 16) & 0xFF, (cm >> 24) & 0xFF
        name = MODE_NAMES[m] if isinstance(m, Mode) else f"custom_mode 0x{cm:08x}"
        if m == Mode.OFFBOARD:
            self.resend_setpoints()
        ack = self.command_long(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                                what=f"set mode {name}")
        self.custom_mode = cm
        if isinstance(m, Mode) and m != Mode.OFFBOARD:  # offboard streams end; the sticks stay
            self.clear_setpoints(keep=("manual",))
        return ack

    @staticmethod
    def _resolve_mode(mode) -> Mode | int:
        """A Mode, or a PX4 custom_mode int for a PX4 mode this firmware does not have."""
        if isinstance(mode, Mode):
            return mode
        if isinstance(mode, str):
            m = mode_from_name(mode)
            if m is None:
                n = mode.strip().upper().replace("_", ".")
                if n in PX4_MAIN:
                    return PX4_MAIN[n] << 16
                if n.startswith("AUTO.") and n[5:] in PX4_AUTO_SUB:
                    return (PX4_MAIN["AUTO"] << 16) | (PX4_AUTO_SUB[n[5:]] << 24)
                raise ValueError(f"unknown mode {mode!r}; known: {', '.join(MODE_NAMES.values())}")
            return m
        return int(mode)

    def takeoff(self, alt_m: float):
        """NAV_TAKEOFF to ``alt_m`` above home (AUTO.TAKEOFF, then AUTO.LOITER)."""
        self.clear_setpoints()
        return self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, float(alt_m),
                                 what=f"TAKEOFF to {alt_m:g} m")

    def land(self):
        """NAV_LAND here (AUTO.LAND)."""
        self.clear_setpoints()
        return self.command_long(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN, what="LAND")

    def set_message_interval(self, msg_id: int | str, hz: float | None):
        """Stream ``msg_id`` (id or name) at ``hz``; 0 stops it, None restores the default."""
        mid = self._msg_id(msg_id)
        if hz is None:
            interval = 0
        elif hz <= 0:
            interval = -1
        else:
            interval = 1e6 / hz
        return self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, interval,
                                 what=f"SET_MESSAGE_INTERVAL {msg_id}")

    def set_link_datagram(self, size_bytes: int = CLIENT_DATAGRAM):
        """Tell a quad-sitl FC this client reads UDP datagrams of up to ``size_bytes``
        (LINK_DATAGRAM, ``simlink.protocol``): its coalesced telemetry (lockstep faster than real
        time) then comes in fewer datagrams, up to that size, where other peers get 1400 bytes."""
        return self.command_long(LINK_DATAGRAM, size_bytes, what="LINK_DATAGRAM")

    def request_message(self, msg_id: int | str, wait: bool = True, timeout: float = 2.0, *,
                        ack_timeout: float | None = None, retries: int | None = None):
        """REQUEST_MESSAGE; with ``wait`` returns the message that answered it (``timeout`` wall s).
        ``ack_timeout`` and ``retries``: as :meth:`command_long`'s ``timeout`` and ``retries``."""
        mid = self._msg_id(msg_id)
        ack = self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mid, timeout=ack_timeout, retries=retries,
                                what=f"REQUEST_MESSAGE {msg_id}")
        if not wait:
            return ack
        name = mavlink.mavlink_map[mid].msgname if mid in mavlink.mavlink_map else None
        m = self.messages.get(name) if name else None
        got = self.pump(timeout, until=lambda x: x.get_msgId() == mid)
        return got or m

    @staticmethod
    def _msg_id(msg_id: int | str) -> int:
        if isinstance(msg_id, str):
            mid = getattr(mavlink, "MAVLINK_MSG_ID_" + msg_id.upper(), None)
            if mid is None:
                raise ValueError(f"unknown message {msg_id!r}")
            return mid
        return int(msg_id)

    def inject_fault(self, spec: str):
        """Plant fault injection through the FC (SIM_FAULT, COMMAND_LONG 31011): ``spec`` as on the
        command line, 'motor2=0.5@30', 'gyro_stuck@20', 'baro_frozen', 'gps_lost', 'clear'; without
        '@T' (simulated s) it applies now.  Raises CommandDenied with the vehicle's reason."""
        from plant.faults import parse_fault

        now = "@" not in spec
        f = parse_fault(spec + "@0" if now else spec)
        return self.command_long(SIM_FAULT, FAULT_KINDS.index(f.kind), f.value, f.motor, NAN if now else f.t_s,
                                 what=f"SIM_FAULT {spec}")

    # ------------------------------------------------------------------ offboard setpoints
    def _set_setpoint(self, kind: str, sender: Callable[[], None]) -> None:
        with self._send_lock:
            self._setpoints.pop(kind, None)
            self._setpoints[kind] = sender
            sender()
            self._last_sp_send = self._keepalive_clock()

    def resend_setpoints(self) -> None:
        """Send every active offboard setpoint again (the firmware needs them at ≥ 1 Hz wall), all
        in one datagram: the FC takes them at one tick, so that two kinds (an attitude with thrust,
        then an altitude target that takes the thrust back) never act apart for the ticks between
        two datagrams, at a time the wall clock chose (the keep-alive resends while the clock runs)."""
        with self._send_lock:
            self._send_as_one(list(self._setpoints.values()))
            self._last_sp_send = self._keepalive_clock()

    def clear_setpoints(self, keep: tuple[str, ...] = ()) -> None:
        """Stop streaming offboard setpoints (the vehicle leaves OFFBOARD after 1 s wall); the
        streams named in ``keep`` ("manual": the sticks) go on."""
        with self._send_lock:
            for k in [k for k in self._setpoints if k not in keep]:
                del self._setpoints[k]

    @property
    def setpoint_active(self) -> bool:
        return bool(self._setpoints)

    def _att_target(self, mask: int, q, rates, thrust: float | None) -> Callable[[], None]:
        ts, tc = self._tgt()
        q = [float(v) for v in q]
        rates = [float(v) for v in rates]
        th = 0.0 if thrust is None else float(thrust)

        def send() -> None:
            self._send(mavlink.MAVLink_set_attitude_target_message(
                int(self.sim_time_s * 1000) & 0xFFFFFFFF, ts, tc, mask, q, rates[0], rates[1], rates[2], th))
        return send

    def send_rates(self, roll: float, pitch: float, yaw: float, thrust: float | None = None) -> None:
        """OFFBOARD body rates in rad/s (FRD); ``thrust`` collective 0..1 (hover ≈ 0.214) or
        None for altitude hold.  Keeps being re-sent until another setpoint or clear_setpoints."""
        mask = _ATT_RATES_ONLY | (_ATT_NO_THRUST if thrust is None else 0)
        self._set_setpoint("attitude", self._att_target(mask, (1.0, 0.0, 0.0, 0.0), (roll, pitch, yaw), thrust))

    def send_rates_dps(self, roll: float, pitch: float, yaw: float, thrust: float | None = None) -> None:
        """:meth:`send_rates` in deg/s."""
        self.send_rates(math.radians(roll), math.radians(pitch), math.radians(yaw), thrust)

    def send_attitude(self, roll: float, pitch: float, yaw: float, thrust: float | None = None,
                      degrees: bool = False) -> None:
        """OFFBOARD attitude (ZYX Euler angles, rad unless ``degrees``); thrust as in send_rates."""
        if degrees:
            roll, pitch, yaw = math.radians(roll), math.radians(pitch), math.radians(yaw)
        mask = _ATT_ANGLES_ONLY | (_ATT_NO_THRUST if thrust is None else 0)
        self._set_setpoint("attitude", self._att_target(mask, list(euler_to_quat(roll, pitch, yaw)), (0, 0, 0), thrust))

    def send_attitude_deg(self, roll: float, pitch: float, yaw: float, thrust: float | None = None) -> None:
        """:meth:`send_attitude` in degrees."""
        self.send_attitude(roll, pitch, yaw, thrust, degrees=True)

    def send_position_target(self, z: float | None = None, vz: float | None = None, x: float | None = None,
                             y: float | None = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: ``z`` m NED (−20 = 20 m up), ``vz`` m/s NED, optional x, y."""
        if z is None and vz is None and x is None and y is None:
            raise ValueError("give at least one of z, vz, x, y")
        if (x is None) != (y is None):
            raise ValueError("give x and y together")
        ts, tc = self._tgt()
        mask = _POS_IGNORE_ALL
        if x is not None:
            mask &= ~(mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE)
        if z is not None:
            mask &= ~mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
        if vz is not None:
            mask &= ~mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
        vals = [0.0 if v is None else float(v) for v in (x, y, z, vz)]

        def send() -> None:
            self._send(mavlink.MAVLink_set_position_target_local_ned_message(
                int(self.sim_time_s * 1000) & 0xFFFFFFFF, ts, tc, mavlink.MAV_FRAME_LOCAL_NED, mask,
                vals[0], vals[1], vals[2], 0.0, 0.0, vals[3], 0.0, 0.0, 0.0, 0.0, 0.0))
        self._set_setpoint("position", send)

    def send_velocity_target(self, vn: float, ve: float, vd: float, yaw: float | None = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED velocity (m/s NED), as MAVSDK's VelocityNedYaw sends it
        (type_mask 2503; yaw rad, None: yaw ignored too)."""
        ts, tc = self._tgt()
        mask = 2503 | (mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE if yaw is None else 0)
        vals = [float(vn), float(ve), float(vd), 0.0 if yaw is None else float(yaw)]

        def send() -> None:
            self._send(mavlink.MAVLink_set_position_target_local_ned_message(
                int(self.sim_time_s * 1000) & 0xFFFFFFFF, ts, tc, mavlink.MAV_FRAME_LOCAL_NED, mask,
                0.0, 0.0, 0.0, vals[0], vals[1], vals[2], 0.0, 0.0, 0.0, vals[3], 0.0))
        self._set_setpoint("position", send)

    def send_altitude_target(self, alt_m: float) -> None:
        """OFFBOARD altitude above home (m, up positive)."""
        self.send_position_target(z=-float(alt_m))

    def manual_control(self, x: float = 0, y: float = 0, z: float = 500, r: float = 0, stream: bool = False) -> None:
        """MANUAL_CONTROL (x pitch, y roll, r yaw in −1000..1000, z throttle 0..1000).
        With ``stream`` it is re-sent like an offboard setpoint."""
        ts, _ = self._tgt()
        vals = [int(round(v)) for v in (x, y, z, r)]

        def send() -> None:
            self._send(mavlink.MAVLink_manual_control_message(ts, vals[0], vals[1], vals[2], vals[3], 0))
        if stream:
            self._set_setpoint("manual", send)
        else:
            send()
