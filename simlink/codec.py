"""The lean MAVLink 2 codec of both processes: the frames of every exchange are packed and parsed
with ``struct`` directly instead of through pymavlink's generic code (a third of the time), byte
for byte what pymavlink makes (tests/test_perf_codec.py checks it); anything else goes through
pymavlink.  Also the wire encodings of values: float32 rounding and PX4's bytewise INT32.
"""
from __future__ import annotations

import inspect
import math
import struct

from simlink import mavlink

try:  # pymavlink's own CRC backend (its x25crc uses it when present)
    from fastcrc.crc16 import mcrf4xx as crc16
except ImportError:  # pragma: no cover
    from pymavlink.generator.mavcrc import x25crc as _x25

    def crc16(b: bytes) -> int:
        return _x25(b).crc

_HDR8 = struct.Struct("<BBBBBBHB")  # MAVLink 2 header after the magic: len, flags, seq, sys, comp, id
_U16 = struct.Struct("<H")
_F32 = struct.Struct("<f")
_I32 = struct.Struct("<i")


def mav2_frame(msg_id: int, crc_extra: bytes, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
    """One unsigned MAVLink 2 frame, byte for byte what pymavlink's ``pack`` makes (trailing
    zero bytes of the payload cut, at least one kept)."""
    p = payload.rstrip(b"\0") or payload[:1]
    body = _HDR8.pack(len(p), 0, 0, seq, sysid, compid, msg_id & 0xFFFF, msg_id >> 16) + p
    return b"\xfd" + body + _U16.pack(crc16(body + crc_extra))


class Lean:
    """A pymavlink message class's wire layout for the lean path: ``pack(*fields)`` the payload
    in wire order, ``crc_extra`` as one byte, the message id."""

    __slots__ = ("cls", "id", "struct", "crc_extra")

    def __init__(self, cls) -> None:
        self.cls = cls
        self.id = cls.id
        self.struct = cls.unpacker
        self.crc_extra = bytes((cls.crc_extra,))

    def frame(self, fields, seq: int, sysid: int, compid: int) -> bytes:
        """The frame of this message with ``fields`` in wire order."""
        return mav2_frame(self.id, self.crc_extra, self.struct.pack(*fields), seq, sysid, compid)

    def payload(self, data: bytes, i: int, ln: int):
        """The fields (wire order) of the unsigned frame data[i:i+ln] after its CRC check, or None."""
        end = i + ln - 2
        if crc16(data[i + 1:end] + self.crc_extra) != (data[end] | data[end + 1] << 8):
            return None
        pl = data[i + 10:end]
        k = len(pl)
        size = self.struct.size
        return self.struct.unpack(pl + bytes(size - k) if k < size else pl[:size])


HIL_SENSOR = Lean(mavlink.MAVLink_hil_sensor_message)
HIL_STATE_QUATERNION = Lean(mavlink.MAVLink_hil_state_quaternion_message)
HIL_ACTUATOR_CONTROLS = Lean(mavlink.MAVLink_hil_actuator_controls_message)
RAW_RPM = Lean(mavlink.MAVLink_raw_rpm_message)
HIL_GPS = Lean(mavlink.MAVLink_hil_gps_message)
BATTERY_STATUS = Lean(mavlink.MAVLink_battery_status_message)

_ENCODERS: dict = {}
_ARG_ENCODERS: dict = {}


def message_class(name: str):
    """The pymavlink class of a message by its name (``"ATTITUDE"``)."""
    return getattr(mavlink, "MAVLink_" + name.lower() + "_message")


def wire_layout(cls) -> list[tuple[str, str, int, int]]:
    """A pymavlink message class's payload fields in wire order, extensions included:
    (name, MAVLink type such as ``"float"`` or ``"char"``, array length (0: a scalar),
    position in the constructor's arguments)."""
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    pos = {name: i for i, name in enumerate(cls.fieldnames)}
    return [(name, types[name], alen, pos[name]) for name, alen in zip(cls.ordered_fieldnames, cls.array_lengths)]


def _packer(cls, ref):
    """A function → payload bytes for a pymavlink message class: the class's Struct fed its fields
    in wire order, each read by the expression ``ref(name, index, is_char)`` (index: constructor
    position; what the class's generated ``pack`` does)."""
    parts = []
    for name, t, alen, pos in wire_layout(cls):
        if t == "char":
            parts.append(ref(name, pos, True))
        elif alen:
            parts += [f"{ref(name, pos, False)}[{i}]" for i in range(alen)]
        else:
            parts.append(ref(name, pos, False))
    pack = cls.unpacker.pack
    return eval(f"lambda m: pack({', '.join(parts)})", {"pack": pack})  # noqa: S307 (generated from pymavlink)


def _encoder(cls):
    """(msg → payload bytes, crc_extra): the fields read straight off a message object."""
    return _packer(cls, lambda n, i, char: f"m._{n}_raw" if char else f"m.{n}"), bytes((cls.crc_extra,))


def _frame(cls, enc, obj, mav) -> bytes:
    """The frame of ``obj`` (a message or its arguments, as ``enc``'s packer reads them), with
    mav's next sequence number, system and component."""
    seq = mav.seq
    mav.seq = (seq + 1) & 0xFF
    return mav2_frame(cls.id, enc[1], enc[0](obj), seq, mav.srcSystem, mav.srcComponent)


def encode(msg, mav) -> bytes:
    """``msg.pack(mav)`` with the lean packer (and mav.seq advanced): same bytes, a third of the
    time.  Falls back to pymavlink when the link signs."""
    cls = type(msg)
    enc = _ENCODERS.get(cls)
    if enc is None:
        enc = _ENCODERS[cls] = _encoder(cls)
    if mav.signing.sign_outgoing:
        return msg.pack(mav)
    return _frame(cls, enc, msg, mav)


def encode_args(cls, args: tuple, mav) -> bytes:
    """``cls(*args).pack(mav)`` without the message object: ``args`` in the constructor's order,
    arrays at their full length, char fields as bytes.  Same bytes as pymavlink's (not for a
    link that signs: see :func:`encode`)."""
    enc = _ARG_ENCODERS.get(cls)
    if enc is None:
        params = list(inspect.signature(cls.__init__).parameters.values())[1:]
        defaults = tuple(p.default for p in params)  # the extension fields' defaults complete args
        enc = _ARG_ENCODERS[cls] = (_packer(cls, lambda n, i, char: f"m[{i}]"), bytes((cls.crc_extra,)),
                                    defaults)
    if len(args) < len(enc[2]):
        args = tuple(args) + enc[2][len(args):]
    return _frame(cls, enc, args, mav)


def unsigned_whole(data) -> bool:
    """Whether ``data`` is one whole unsigned MAVLink 2 frame, as long as its header says (its
    CRC not checked: ``Lean.payload`` does)."""
    n = len(data)
    return n >= 12 and data[0] == 0xFD and not data[2] & 1 and n == data[1] + 12


def reframe(raw, lean: Lean, mav) -> bytes | None:
    """An undecoded unsigned MAVLink 2 frame (a :class:`RawFrame` of ``lean``'s message) sent on
    as this sender's (mav's seq, system and component): the payload's bytes kept, as decoding and
    packing again would make them; None if its CRC fails or it is signed."""
    data = raw.data
    n = len(data)
    if not unsigned_whole(data):
        return None
    end = n - 2
    if crc16(data[1:end] + lean.crc_extra) != (data[end] | data[end + 1] << 8):
        return None
    seq = mav.seq
    mav.seq = (seq + 1) & 0xFF
    return mav2_frame(lean.id, lean.crc_extra, data[10:end], seq, mav.srcSystem, mav.srcComponent)


class RawFrame:
    """A frame left undecoded (see ``split_datagram(raw_ids=...)``); ``decode()`` when needed."""

    __slots__ = ("msg_id", "data", "mav")

    def __init__(self, msg_id: int, data: bytes, mav) -> None:
        self.msg_id, self.data, self.mav = msg_id, data, mav

    def get_type(self) -> str:
        return "RAW"

    def decode(self):
        try:
            return self.mav.decode(bytearray(self.data))
        except Exception:
            return None


def split_datagram(mav, data: bytes, raw_ids: frozenset = frozenset(), lean: dict | None = None) -> list | None:
    """Decode every MAVLink frame of one datagram; None if any part is malformed
    (bad magic, truncated, bad CRC, unknown message id).  MAVLink 2 frames whose id is in
    ``raw_ids`` are returned undecoded as :class:`RawFrame` (not even CRC-checked: decode on use).
    ``lean`` maps a message id to ``parse(data, i, ln)`` for unsigned MAVLink 2 frames of that id:
    the message, or None for a bad frame (a faster path than pymavlink's for hot messages)."""
    out = []
    i, n = 0, len(data)
    try:
        while i < n:
            magic = data[i]
            if magic == 0xFD:
                if i + 10 > n:
                    return None
                ln = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
                if i + ln > n:
                    return None
                mid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
                if lean is not None and mid in lean and not data[i + 2] & 1:
                    m = lean[mid](data, i, ln)
                    if m is None:
                        return None
                    out.append(m)
                    i += ln
                    continue
                if mid in raw_ids:
                    out.append(RawFrame(mid, data[i:i + ln], mav))
                    i += ln
                    continue
            elif magic == 0xFE:
                if i + 6 > n:
                    return None
                ln = 8 + data[i + 1]
                if i + ln > n:
                    return None
            else:
                return None
            m = mav.decode(bytearray(data[i:i + ln]))
            if isinstance(m, mavlink.MAVLink_unknown) or m.get_type() == "BAD_DATA":
                return None
            out.append(m)
            i += ln
    except Exception:  # MAVError, struct.error, ValueError, TypeError … never crash on input
        return None
    return out


def lean_hil_sensor(data: bytes, i: int, ln: int):
    """HIL_SENSOR (a pymavlink message object) parsed with struct after its CRC check (None if
    the CRC is wrong): a ``split_datagram`` lean parser."""
    f = HIL_SENSOR.payload(data, i, ln)
    return None if f is None else HIL_SENSOR.cls(*f)


def _fill_method(names: tuple, doc: str):
    """A method ``fill(self, f)`` setting the attributes ``names`` from the tuple ``f``, in order."""
    ns: dict = {}
    exec("def fill(self, f):\n    " + ", ".join(f"self.{n}" for n in names) + " = f", ns)  # noqa: S102
    ns["fill"].__doc__ = doc
    return ns["fill"]


class _Refilled:
    """A message of the simulator link refilled in place by the lean parser :meth:`parser` makes
    (pymavlink's field names; ``get_type`` as pymavlink's): the FC's frame path reads it without
    an object per frame.  Subclasses name the message (``LEAN``, a :class:`Lean`) and ``fill``
    from its wire-order fields."""

    __slots__ = ()
    LEAN: Lean
    TYPE: str  # the message's name (from LEAN)

    def __init_subclass__(cls, **kw) -> None:
        super().__init_subclass__(**kw)
        cls.TYPE = cls.LEAN.cls.msgname

    def __init__(self) -> None:
        self.fill(self.LEAN.struct.unpack(bytes(self.LEAN.struct.size)))

    def get_type(self) -> str:
        return self.TYPE

    def parser(self):
        """A ``split_datagram`` lean parser of the message that refills this object (after the
        CRC check; None for a bad frame) and returns it."""
        payload, fill = self.LEAN.payload, self.fill

        def parse(data: bytes, i: int, ln: int):
            f = payload(data, i, ln)
            if f is None:
                return None
            fill(f)
            return self
        return parse


class SensorFrame(_Refilled):
    """HIL_SENSOR's fields, refilled for every frame."""

    __slots__ = tuple(HIL_SENSOR.cls.ordered_fieldnames)
    LEAN = HIL_SENSOR
    fill = _fill_method(__slots__, "Set every field from the wire-order tuple ``f``.")


class GpsFix(_Refilled):
    """HIL_GPS's fields, refilled for every fix (the firmware keeps the last one for GPS_RAW_INT)."""

    __slots__ = tuple(HIL_GPS.cls.ordered_fieldnames)
    LEAN = HIL_GPS
    fill = _fill_method(__slots__, "Set every field from the wire-order tuple ``f``.")


class BatteryReading(_Refilled):
    """BATTERY_STATUS as the FC reads it off the simulator link: ``voltages`` (mV per cell, 10,
    65535 unused), ``current_battery`` (cA, -1 unknown), ``fault_bitmask``."""

    __slots__ = ("voltages", "current_battery", "fault_bitmask")
    LEAN = BATTERY_STATUS

    def fill(self, f) -> None:
        """From the wire-order fields (arrays flattened): current_consumed, energy_consumed,
        temperature, voltages[10], current_battery, ..., fault_bitmask last."""
        self.voltages = list(f[3:13])
        self.current_battery = f[13]
        self.fault_bitmask = f[-1]


class RpmSample:
    """RAW_RPM as the FC takes it off the simulator link: ``index`` (0..3 = motors 1..4) and
    ``frequency`` (RPM)."""

    __slots__ = ("frequency", "index")

    def get_type(self) -> str:
        return "RAW_RPM"


def lean_raw_rpm(data: bytes, i: int, ln: int):
    """RAW_RPM as a :class:`RpmSample` after its CRC check (None if wrong): a ``split_datagram``
    lean parser."""
    f = RAW_RPM.payload(data, i, ln)
    if f is None:
        return None
    r = RpmSample()
    r.frequency, r.index = f
    return r


class Actuators:
    """HIL_ACTUATOR_CONTROLS as the plant uses it (from the lean parser)."""

    __slots__ = ("time_usec", "controls", "mode", "flags")

    def __init__(self, time_usec: int, controls, mode: int, flags: int) -> None:
        self.time_usec, self.controls, self.mode, self.flags = time_usec, controls, mode, flags

    def get_type(self) -> str:
        return "HIL_ACTUATOR_CONTROLS"


def parse_actuators(data: bytes) -> Actuators | None:
    """A datagram that is exactly one unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS with a good CRC →
    its content; None for anything else (the generic parser takes it)."""
    n = len(data)
    if n < 12 or data[0] != 0xFD or data[2] or (data[7] | data[8] << 8 | data[9] << 16) != HIL_ACTUATOR_CONTROLS.id:
        return None
    if 12 + data[1] != n:
        return None
    f = HIL_ACTUATOR_CONTROLS.payload(data, 0, n)
    if f is None:
        return None
    return Actuators(f[0], list(f[2:18]), f[18], f[1])


def f32(v: float) -> float:
    """v rounded to float32 (what travels in a MAVLink float field); ±inf if out of range."""
    try:
        return _F32.unpack(_F32.pack(v))[0]
    except OverflowError:
        return math.copysign(math.inf, v)


def int_to_wire(v: int) -> float:
    """PX4's bytewise INT32 parameter encoding: the int's four bytes read as a float32."""
    return _F32.unpack(_I32.pack(int(v)))[0]


def wire_to_int(v: float) -> int:
    """The inverse of :func:`int_to_wire`."""
    return _I32.unpack(_F32.pack(v))[0]
