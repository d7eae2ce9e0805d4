"""The parameter protocol on the ground links, as PX4 serves it: PARAM_REQUEST_LIST answered
by paced PARAM_VALUEs carrying count and index, PARAM_REQUEST_READ by name or index, PARAM_SET
always answered by PARAM_VALUE (the old value when refused, with a STATUSTEXT saying why).
Integers travel bytewise in the float field (MAV_PARAM_TYPE_INT32, PARAM_ENCODE_BYTEWISE)."""
from __future__ import annotations

import math

from fc_firmware.params import ParamError
from simlink import mavlink
from simlink.codec import f32, int_to_wire, wire_to_int

PARAM_BATCH = 16          # PARAM_VALUE per batch of a download
PARAM_BATCH_PERIOD_S = 0.002  # wall s between batches
_INT_PARAM_TYPES = (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT16,
                    mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32)


class ParamProtocol:
    """Mixin of :class:`fc_firmware.mavlink.services.Services`: the parameter messages."""

    def param_value(self, name: str, index: int | None = None):
        reg = self.fw.params
        d = reg.definition(name)
        v = reg[name]
        if index is None:
            index = reg.index(name)
        if d.kind == "int":
            return mavlink.MAVLink_param_value_message(name.encode(), int_to_wire(int(v)),
                                                       mavlink.MAV_PARAM_TYPE_INT32, len(reg), index)
        return mavlink.MAVLink_param_value_message(name.encode(), v, mavlink.MAV_PARAM_TYPE_REAL32, len(reg), index)

    def _param_request_list(self, link, addr, msg, now) -> None:
        link.param_queue.clear()
        link.param_queue.extend(range(len(self.fw.params)))
        link.param_next = 0.0

    def _param_request_read(self, link, addr, msg, now) -> None:
        reg = self.fw.params
        try:
            if msg.param_index >= 0:
                name = reg.by_index(msg.param_index)
            else:
                name = msg.param_id
                reg.definition(name)
        except ParamError as e:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param read: {e}", link, addr)
            return
        link.send(self.param_value(name), addr)

    def _param_set(self, link, addr, msg, now) -> None:
        reg = self.fw.params
        name = msg.param_id
        try:
            d = reg.definition(name)
        except ParamError:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param set: unknown parameter {name}"[:50], link, addr)
            return  # nothing to answer with: no such parameter
        if msg.param_type in _INT_PARAM_TYPES:
            value: float = float(wire_to_int(msg.param_value))
        else:
            value = msg.param_value
        old = reg[name]
        if math.isfinite(value):
            # a float32 round trip of the current value or of a bound is that value
            if f32(value) == f32(old):
                value = old
            elif f32(value) == f32(d.min):
                value = d.min
            elif f32(value) == f32(d.max):
                value = d.max
        try:
            new = reg.set(name, value)
        except ParamError as e:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param rejected: {e}"[:50], link, addr)
            self.log(f"fc: PARAM_SET rejected: {e}")
            self.send_all(self.param_value(name))
            return
        if new != old:
            self.persist(name, new)
            if name == "SYS_LOOP_HZ":
                self.forward_clock(self.param_value(name))
        self._flush_fw_messages()
        self.send_all(self.param_value(name))

    def _pump_params(self, now: float) -> None:
        for ln in self.links:
            q = ln.param_queue
            if not q or now < ln.param_next:
                continue
            ln.param_next = now + PARAM_BATCH_PERIOD_S
            reg = self.fw.params
            for _ in range(min(PARAM_BATCH, len(q))):
                i = q.popleft()
                ln.send(self.param_value(reg.by_index(i), i))

    def param_queue_active(self) -> bool:
        """A download is in progress on some link (the loop then polls faster)."""
        return any(ln.param_queue for ln in self.links)
