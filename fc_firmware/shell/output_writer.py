"""The FC's every-frame answer on the simulator link: HIL_ACTUATOR_CONTROLS of the firmware's
tick written by one compiled call (``simlink.mav2.write_actuators``) into one reused buffer,
byte for byte what ``simlink.codec.encode`` makes of the message (tests/test_perf_codec.py)."""
from __future__ import annotations

import numpy as np

from simlink.codec import encode
from simlink.jit import entry
from simlink.mav2 import write_actuators

_BUF_BYTES = 96  # HIL_ACTUATOR_CONTROLS: 12 + 81 bytes at most
_T_MAX = (1 << 63) - 1  # µs: a later time_usec (a u64 on the wire) is no int64 for the compiled writer
# its entry point, loaded at import (numba's cache): a fork server's children find it loaded
_WRITE = entry(write_actuators, np.zeros(_BUF_BYTES, dtype=np.uint8), 0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0)


class OutputWriter:
    """``frame(out)``: the MAVLink 2 frame of ``out`` on the link ``mav`` (its next sequence
    number).  The firmware's newest output (``fw.last_output``, whose controls past the four
    motors are zero) is written by the compiled writer into this object's buffer and returned as
    a memoryview of it, valid until the next call; any other message, a link that signs, or a
    time past int64 goes through ``encode`` (bytes)."""

    __slots__ = ("fw", "mav", "_buf", "_u8", "_mv")

    def __init__(self, fw, mav) -> None:
        self.fw = fw  # the Firmware (its last_output is looked up per call: a reboot makes new ones)
        self.mav = mav
        self._buf = bytearray(_BUF_BYTES)
        self._u8 = np.frombuffer(self._buf, dtype=np.uint8)
        self._mv = memoryview(self._buf)

    def frame(self, out):
        mav = self.mav
        if out is not self.fw.last_output or mav.signing.sign_outgoing or out.time_usec > _T_MAX:
            return encode(out, mav)
        seq = mav.seq
        mav.seq = (seq + 1) & 0xFF
        c = out.controls
        n = _WRITE(self._u8, out.time_usec, c[0], c[1], c[2], c[3], out.mode, out.flags, seq, mav.srcSystem,
                   mav.srcComponent)
        return self._mv[:n]
