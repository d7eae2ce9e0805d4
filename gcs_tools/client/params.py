"""The parameter protocol from the ground: PARAM_REQUEST_READ / _LIST, PARAM_SET, and PX4's
bytewise encoding of integer parameters in PARAM_VALUE.param_value (the int's bytes read as a
float32; narrower types zero-extended)."""
from __future__ import annotations

import math
import time

from simlink import mavlink
from simlink.codec import f32, int_to_wire, wire_to_int

from gcs_tools.client.errors import LinkTimeout, ParamError, ParamNotFound, ParamRejected

_REAL = (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_REAL64)
_INT_BITS = {  # MAV_PARAM_TYPE → (bits, signed)
    mavlink.MAV_PARAM_TYPE_INT32: (32, True), mavlink.MAV_PARAM_TYPE_UINT32: (32, False),
    mavlink.MAV_PARAM_TYPE_INT16: (16, True), mavlink.MAV_PARAM_TYPE_UINT16: (16, False),
    mavlink.MAV_PARAM_TYPE_INT8: (8, True), mavlink.MAV_PARAM_TYPE_UINT8: (8, False),
}


def decode_param(value: float, param_type: int) -> float | int:
    """PARAM_VALUE.param_value → Python value (an int for the integer types)."""
    bits = _INT_BITS.get(param_type)
    if bits is None:
        return value
    n, signed = bits
    i = wire_to_int(value) & ((1 << n) - 1)
    return i - (1 << n) if signed and i >> (n - 1) else i


def encode_param(value: float, param_type: int) -> float:
    """Python value → the float that goes into PARAM_SET.param_value (other types as INT32)."""
    if param_type in _REAL:
        return float(value)
    v = float(value)
    if not math.isfinite(v) or v != round(v):
        raise ParamError(f"{value!r} is not an integer")
    iv = int(round(v))
    n, signed = _INT_BITS.get(param_type, (32, True))
    lo, hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if signed else (0, (1 << n) - 1)
    if not lo <= iv <= hi:
        raise ParamError(f"{value!r} does not fit the parameter's integer type")
    u = iv & ((1 << n) - 1)
    return int_to_wire(u - (1 << 32) if u >> 31 else u)


def _param_name(m) -> str:
    name = m.param_id if isinstance(m.param_id, str) else bytes(m.param_id).decode("ascii", "replace")
    return name.rstrip("\0")


class ParamsMixin:
    """Vehicle methods of the parameter protocol; values cached in ``param_cache`` (by name,
    decoded) and ``param_types`` from every PARAM_VALUE."""

    def _on_PARAM_VALUE(self, m) -> None:
        name = _param_name(m)
        self.param_types[name] = m.param_type
        self.param_cache[name] = decode_param(m.param_value, m.param_type)
        self.param_count = m.param_count

    @staticmethod
    def _param_id(name: str) -> str:
        if not name or len(name) > 16:
            raise ParamError(f"parameter name {name!r}: must be 1..16 characters")
        return name

    def _wait_param(self, name: str | None, index: int | None, timeout: float):
        def match(m) -> bool:
            if m.get_type() != "PARAM_VALUE":
                return False
            pid = m.param_id.rstrip("\0") if isinstance(m.param_id, str) else m.param_id
            if name is not None:
                return pid == name
            return m.param_index == index
        return self.pump(timeout, until=match)

    def get_param(self, name: str, timeout: float | None = None, retries: int | None = None) -> float | int:
        """PARAM_REQUEST_READ by name (``timeout`` wall s per try); ints decoded."""
        ts, tc = self._tgt()
        name = self._param_id(name)
        timeout = self.ack_timeout if timeout is None else timeout
        n_text0 = len(self.statustexts)
        for _ in range(max(1, self.retries if retries is None else retries)):
            self._send(mavlink.MAVLink_param_request_read_message(ts, tc, name.encode("ascii"), -1))
            m = self._wait_param(name, None, timeout)
            if m is not None:
                return self.param_cache[name]
        texts = self.texts(n_text0)
        raise ParamNotFound(f"parameter {name}: no PARAM_VALUE" + (f": {'; '.join(texts)}" if texts else ""))

    def get_param_by_index(self, index: int, timeout: float | None = None) -> tuple[str, float | int]:
        """PARAM_REQUEST_READ by index → (name, value)."""
        ts, tc = self._tgt()
        timeout = self.ack_timeout if timeout is None else timeout
        for _ in range(max(1, self.retries)):
            self._send(mavlink.MAVLink_param_request_read_message(ts, tc, b"", int(index)))
            m = self._wait_param(None, index, timeout)
            if m is not None:
                name = m.param_id.rstrip("\0")
                return name, self.param_cache[name]
        raise ParamNotFound(f"parameter index {index}: no PARAM_VALUE")

    def set_param(self, name: str, value: float | int, timeout: float | None = None) -> float | int:
        """PARAM_SET; returns the stored value.  Raises :class:`ParamRejected` with the vehicle's
        reason when the answer carries a different (the old) value."""
        ts, tc = self._tgt()
        name = self._param_id(name)
        ptype = self.param_types.get(name)
        if ptype is None:
            self.get_param(name)
            ptype = self.param_types[name]
        timeout = self.ack_timeout if timeout is None else timeout
        wire = encode_param(value, ptype)
        n_text0 = len(self.statustexts)
        m = None
        for _ in range(max(1, self.retries)):
            self._send(mavlink.MAVLink_param_set_message(ts, tc, name.encode("ascii"), wire, ptype))
            m = self._wait_param(name, None, timeout)
            if m is not None:
                break
        if m is None:
            raise LinkTimeout(f"PARAM_SET {name}: no PARAM_VALUE after {self.retries} tries")
        got = self.param_cache[name]
        if ptype in _REAL:
            want = f32(float(value))
            ok = (got == want) or (math.isnan(got) and math.isnan(want))
        else:
            ok = got == int(round(float(value)))
        if not ok:
            raise ParamRejected(name, value, got, self._collect_texts(n_text0))
        return got

    def params(self, timeout: float = 30.0, quiet: float = 1.0, rounds: int = 5) -> dict[str, float | int]:
        """Download the full list (PARAM_REQUEST_LIST; ``timeout`` and ``quiet`` in wall s),
        asking again by index for the ones that did not arrive.  {name: value} in index order."""
        ts, tc = self._tgt()
        by_index: dict[int, str] = {}
        count = [-1]

        def collect(m) -> None:
            if m.get_type() == "PARAM_VALUE" and 0 <= m.param_index < 65535:
                by_index[m.param_index] = m.param_id.rstrip("\0")
                count[0] = m.param_count

        self.add_listener(collect)
        try:
            deadline = time.monotonic() + timeout
            self._send(mavlink.MAVLink_param_request_list_message(ts, tc))
            last_n, last_change = -1, time.monotonic()
            while time.monotonic() < deadline:
                self.pump(0.05)
                n = len(by_index)
                if n != last_n:
                    last_n, last_change = n, time.monotonic()
                if count[0] >= 0 and n >= count[0]:
                    break
                if time.monotonic() - last_change > quiet:
                    break
            if count[0] < 0:
                raise LinkTimeout(f"PARAM_REQUEST_LIST: no PARAM_VALUE within {quiet:g} s")
            for _ in range(rounds):
                missing = [i for i in range(count[0]) if i not in by_index]
                if not missing or time.monotonic() >= deadline:
                    break
                for i in missing:
                    self._send(mavlink.MAVLink_param_request_read_message(ts, tc, b"", i))
                    self._wait_param(None, i, min(self.ack_timeout, max(0.0, deadline - time.monotonic())))
            missing = [i for i in range(count[0]) if i not in by_index]
            if missing:
                raise ParamError(f"parameter download incomplete: {len(missing)} of {count[0]} missing "
                                 f"(indices {missing[:10]}...)")
        finally:
            self.remove_listener(collect)
        return {by_index[i]: self.param_cache[by_index[i]] for i in range(count[0])}
