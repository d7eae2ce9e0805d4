"""The FC shell's datagrams: a simulator-link datagram split into its messages (HIL_SENSOR and
the other sensor messages parsed lean into reused objects, the truth left undecoded unless the
estimator uses it) and handed to the firmware and the services, and a ground-link datagram
served.  Used by the FC process (``fc_firmware.shell.loop``) and the in-process link
(``gcs_tools.inproc_link``)."""
from __future__ import annotations

from fc_firmware.firmware import Firmware
from fc_firmware.mavlink.link import Link
from fc_firmware.mavlink.services import Services
from simlink import mavlink
from simlink.codec import (BatteryReading, GpsFix, RawFrame, SensorFrame, lean_hil_sensor, lean_raw_rpm,
                           split_datagram)

_SENSOR_ID, _TRUTH_ID = mavlink.MAVLINK_MSG_ID_HIL_SENSOR, mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
_LAZY = frozenset((_TRUTH_ID,))
_LEAN_SIM = {mavlink.MAVLINK_MSG_ID_HIL_SENSOR: lean_hil_sensor}


def split_sim_datagram(mav, data: bytes, truth_lazy: bool, lean: dict | None = None) -> list | None:
    """``split_datagram`` for the simulator link: HIL_SENSOR parsed lean (CRC, struct; into a
    reused :class:`simlink.codec.SensorFrame` with ``lean={HIL_SENSOR id: frame.parser()}``)
    and, with truth_lazy, HIL_STATE_QUATERNION left undecoded; other frames through pymavlink.
    Same result and the same rejections (bad magic, truncated, bad CRC, unknown id: None).
    Nine frames in ten are HIL_SENSOR then the truth and nothing else: with truth_lazy those are
    split without the generic loop (the same result)."""
    lean = lean or _LEAN_SIM
    if truth_lazy:
        n = len(data)
        # unsigned MAVLink 2 HIL_SENSOR at 0 (id 107, little endian in bytes 7..9) ...
        if n > 24 and data[0] == 0xFD and not data[2] & 1 and data[7] == _SENSOR_ID and not data[8] and not data[9]:
            i = 12 + data[1]
            # ... then the truth (id 115), ending the datagram
            if (i + 10 <= n and data[i] == 0xFD and data[i + 7] == _TRUTH_ID and not data[i + 8] and not data[i + 9]
                    and i + 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0) == n
                    and _TRUTH_ID not in lean and _SENSOR_ID in lean):
                try:
                    m = lean[_SENSOR_ID](data, 0, i)
                except Exception:  # as split_datagram: never crash on input
                    return None
                return None if m is None else [m, truth_raw(mav, data, i)]
    return split_datagram(mav, data, _LAZY if truth_lazy else frozenset(), lean)


def sim_lean_parsers() -> dict:
    """The FC's lean parsers of the simulator link's sensor messages, for
    :func:`split_sim_datagram`: HIL_SENSOR, HIL_GPS and BATTERY_STATUS each into one reused
    object (SensorFrame, GpsFix, BatteryReading), RAW_RPM as RpmSamples."""
    return {mavlink.MAVLINK_MSG_ID_HIL_SENSOR: SensorFrame().parser(),
            mavlink.MAVLINK_MSG_ID_HIL_GPS: GpsFix().parser(),
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: BatteryReading().parser(),
            mavlink.MAVLINK_MSG_ID_RAW_RPM: lean_raw_rpm}


def frame_messages(fw: Firmware, svc: Services, msgs: list) -> None:
    """A sensor frame's messages besides HIL_SENSOR → the firmware and the services: the truth
    (HIL_STATE_QUATERNION, or left undecoded), HIL_GPS, BATTERY_STATUS, ESC telemetry (RAW_RPM)
    and the plant's count of dropped datagrams (SYS_STATUS).  Called before the tick, by this
    shell and by the in-process link (``gcs_tools.inproc_link``)."""
    if len(msgs) == 2 and type(msgs[1]) is RawFrame and msgs[0].get_type() == "HIL_SENSOR":
        usual_frame(svc, msgs[1])  # the usual frame (nine in ten): HIL_SENSOR, then the truth undecoded
        return
    for m in msgs:
        t = m.get_type()
        if t == "HIL_STATE_QUATERNION":
            fw.handle_sim_message(m)
            svc.truth = m
        elif t == "RAW":  # truth nobody uses now: kept for REQUEST_MESSAGE
            svc.truth = None
            svc.truth_raw = m
        elif t in ("HIL_GPS", "BATTERY_STATUS"):
            fw.handle_sim_message(m)
        elif t == "RAW_RPM" and 0 <= m.index < 4:
            svc.rpm[m.index] = m
        elif t == "SYS_STATUS":  # the plant's dropped datagrams on the simulator port
            svc.plant_errors = m.errors_comm


def usual_frame(svc: Services, truth: RawFrame) -> None:
    """The usual sensor frame's truth, left undecoded (``truth``), to the services: kept for
    REQUEST_MESSAGE and the truth stream (by :func:`frame_messages` and the compiled frame)."""
    svc.truth = None
    svc.truth_raw = truth


def truth_raw(mav, data: bytes, i: int) -> RawFrame:
    """The truth frame at data[i:] of the usual sensor frame, undecoded (a RawFrame of mav)."""
    return RawFrame(_TRUTH_ID, data[i:], mav)


def ground_datagram(svc: Services, link: Link, data: bytes, addr, now: float, log) -> None:
    """One datagram from a peer of a ground link (GCS or API): parsed (a bad or wrongly signed
    one counted and, if signed wrong, said to the peer), the peer noted (a new one is sent a
    HEARTBEAT at once), each message to ``Services.handle`` (``now``: the wall clock, s).
    Called by this shell and by the in-process link."""
    st = link.stats
    st.rx += 1
    msgs = split_datagram(link.rx_mav, data)
    if msgs is None:
        if link.signing and link.signature_rejections() > st.rx_unsigned:
            st.rx_unsigned = link.signature_rejections()
            svc.unsigned_rejected(link, addr)
        else:
            st.rx_bad += 1
        return
    if link.heard(addr, now):
        log(f"fc: {link.name} peer {addr[0]}:{addr[1]}")
        link.send(svc.heartbeat(), addr)  # a new peer need not wait up to a second for the 1 Hz one
    for m in msgs:
        st.rx_msgs += 1
        try:
            svc.handle(link, addr, m, now)
        except Exception as e:  # a bug on one message must not stop the vehicle
            log(f"fc: error handling {m.get_type()} from {addr}: {e!r}")
