"""A lean receive path for the telemetry the recorder records.

Unsigned MAVLink 2 frames of the types in :data:`LEAN_TYPES` are CRC-checked and unpacked with
``struct`` straight from the datagram (MAVLink 2's truncated trailing zero bytes padded back) into
light message objects: a tuple with pymavlink's attribute names and values, its ``get_type``,
``get_srcSystem``, ``get_srcComponent``, ``get_seq``, ``get_msgbuf``, ``to_dict``.  No pymavlink
object is built for them (pymavlink's ``parse_buffer`` costs ~7 µs a message, this ~1.5 µs).
Every other frame, a frame with a bad CRC, a signed or MAVLink 1 frame and whatever follows a
malformed one go to pymavlink's parser, as do all frames while the link has a signing key.

``LeanParser(mav)`` is a ``Vehicle.set_datagram_parser`` parser: ``parser(datagram)`` → messages.
"""
from __future__ import annotations

from operator import itemgetter

from simlink.codec import crc16, message_class, wire_layout

LEAN_TYPES = ("HIL_STATE_QUATERNION", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
              "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW", "NAMED_VALUE_FLOAT",
              "DEBUG_VECT", "RAW_RPM", "DEBUG_FLOAT_ARRAY", "BATTERY_STATUS")


def _text(raw: bytes) -> str:
    """A char[] field as pymavlink gives it: up to the first NUL, ASCII ('?' for other bytes)."""
    return raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")


class LeanMessage(tuple):
    """Base of the lean message classes: the payload's fields in wire order, then source system,
    source component, sequence number and the frame's bytes."""

    __slots__ = ()
    _type = "UNKNOWN"
    _id = -1
    _fieldnames: tuple = ()
    _n = 0  # number of wire items (where the header items start)

    def get_type(self) -> str:
        return self._type

    def get_msgId(self) -> int:
        return self._id

    def get_srcSystem(self) -> int:
        return self[self._n]

    def get_srcComponent(self) -> int:
        return self[self._n + 1]

    def get_seq(self) -> int:
        return self[self._n + 2]

    def get_msgbuf(self) -> bytes:
        return self[self._n + 3]

    def get_fieldnames(self) -> list:
        return list(self._fieldnames)

    def get_signed(self) -> bool:
        return False

    def to_dict(self) -> dict:
        d = {"mavpackettype": self._type}
        for f in self._fieldnames:
            d[f] = getattr(self, f)
        return d

    def __str__(self) -> str:
        return f"{self._type} {{" + ", ".join(f"{f} : {getattr(self, f)}" for f in self._fieldnames) + "}"

    __repr__ = __str__


def lean_class(cls) -> type:
    """The lean message class of a pymavlink message class: one property per field, reading the
    wire-order tuple (arrays as lists, char[] as str like pymavlink, ``_NAME_raw`` the bytes)."""
    ns: dict = {"__slots__": (), "_type": cls.msgname, "_id": cls.id, "_fieldnames": tuple(cls.fieldnames)}
    k = 0
    for name, t, alen, _ in wire_layout(cls):
        if t == "char":  # one "Ns" item
            ns[name] = property(lambda s, k=k: _text(s[k]))
            ns[f"_{name}_raw"] = property(itemgetter(k))
            k += 1
        elif alen:
            ns[name] = property(lambda s, a=k, b=k + alen: list(s[a:b]))
            k += alen
        else:
            ns[name] = property(itemgetter(k))
            k += 1
    if k != len(cls.unpacker.unpack(bytes(cls.unpacker.size))):  # pragma: no cover (a layout we do not know)
        raise ValueError(f"{cls.msgname}: cannot map its wire layout")
    ns["_n"] = k
    return type(f"Lean_{cls.msgname}", (LeanMessage,), ns)


def _entry(name: str):
    cls = message_class(name)
    return cls.id, (cls.unpacker, bytes((cls.crc_extra,)), lean_class(cls))


class LeanParser:
    """``parser(datagram)`` → its messages: lean objects for the unsigned MAVLink 2 frames of
    ``types``, pymavlink's (``mav.parse_buffer``) for the rest; see the module's docstring."""

    def __init__(self, mav, types=LEAN_TYPES) -> None:
        self.mav = mav
        self.table = dict(_entry(t) for t in types)
        self.lean = 0  # frames decoded on the lean path
        self.fallback = 0  # datagrams or frames handed to pymavlink

    def __call__(self, data: bytes) -> list:
        mav = self.mav
        if mav.signing.secret_key is not None:  # pymavlink checks the signatures
            self.fallback += 1
            return mav.parse_buffer(data) or []
        table = self.table
        out = []
        i, n, k = 0, len(data), 0
        while i < n:
            if data[i] != 0xFD or i + 12 > n or data[i + 2]:  # not an unsigned, flag-free MAVLink 2 frame
                break
            plen = data[i + 1]
            ln = plen + 12
            if i + ln > n:
                break
            e = table.get(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
            end = i + ln - 2
            if e is not None:
                st, extra, cls = e
                if crc16(data[i + 1:end] + extra) == (data[end] | data[end + 1] << 8):
                    if plen >= st.size:
                        f = st.unpack_from(data, i + 10)
                    else:  # MAVLink 2 cut the payload's trailing zero bytes
                        f = st.unpack(data[i + 10:end] + bytes(st.size - plen))
                    out.append(tuple.__new__(cls, f + (data[i + 5], data[i + 6], data[i + 4], data[i:i + ln])))
                    k += 1
                    i += ln
                    continue
            self.fallback += 1  # another type, or a bad CRC (pymavlink says BAD_DATA)
            ms = mav.parse_buffer(data[i:i + ln])
            if ms:
                out.extend(ms)
            i += ln
        self.lean += k
        if i < n:
            self.fallback += 1
            ms = mav.parse_buffer(data[i:])
            if ms:
                out.extend(ms)
        return out
