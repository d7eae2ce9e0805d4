"""The plant's end of the simulator link: one UDP socket, the FC's address, sending with the
test-only link faults (``--link-loss P`` drops that fraction of sensor frames, seeded;
``--link-delay MS`` holds every frame back; ``--link-reorder`` lets the next frame overtake a
few), and receiving (busy-polled briefly, then select) into one reused buffer, the FC's
every-frame answer read there by one compiled call (``simlink.mav2.read_actuators``)."""
from __future__ import annotations

import select
import time

import numpy as np

from simlink.mav2 import ACT_CRC, ACT_ID, read_actuators
from simlink.codec import Actuators, encode
from simlink.jit import entry
from simlink.udp import poll_ready

REORDER_P = 0.05  # --link-reorder: the fraction of datagrams overtaken by the next one
RX_BUF_BYTES = 4096  # a datagram longer than this is cut (and then fails its CRC): none of the FC's is


class SimLinkIO:
    """Mixin of :class:`plant.shell.loop.PlantShell`: the socket's sending and receiving."""

    def _bind_sim(self, sock) -> None:
        """Use ``sock`` (a non-blocking UDP socket, bound) as the simulator link."""
        self.sock = sock
        self._ready = poll_ready(sock)
        self._rbuf = bytearray(RX_BUF_BYTES)
        self._rbuf_u8 = np.frombuffer(self._rbuf, dtype=np.uint8)
        self._act = np.zeros(18)  # the answer read: controls[16], mode, flags
        self._read_act = entry(read_actuators, self._rbuf_u8, 0, ACT_ID, ACT_CRC, self._act)

    def _pack(self, msg) -> bytes:
        """msg as one MAVLink 2 frame of this link (the next sequence number): pymavlink's bytes,
        by ``simlink.codec.encode``'s lean packer."""
        return encode(msg, self.mav)

    def _send(self, data: bytes, lossy: bool) -> None:
        if self.fc_addr is None:
            return
        if lossy and self.link_loss > 0.0 and self.loss_rng.random() < self.link_loss:
            self.stats.tx_dropped += 1
            return
        if lossy and (self.link_delay_s > 0.0 or self.link_reorder):
            # test-only faults: hold the datagram back (delay), or let the next one overtake it
            due = time.perf_counter() + self.link_delay_s
            if self.link_reorder and self.loss_rng.random() < REORDER_P:
                due += self.link_delay_s + 0.003
            self._delayed.append((due, data))
            self._flush_delayed()
            return
        self._sendto(data)

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.fc_addr)
            self.stats.tx += 1
        except OSError:
            pass

    def _flush_delayed(self) -> None:
        """Send the held-back datagrams whose time has come (in due order, so late ones are overtaken)."""
        if not self._delayed:
            return
        now = time.perf_counter()
        due = sorted((d for d in self._delayed if d[0] <= now), key=lambda d: d[0])
        if due:
            self._delayed = [d for d in self._delayed if d[0] > now]
            for _, data in due:
                self._sendto(data)

    def _recv(self, timeout: float, idle: bool = False):
        """Wait up to timeout for one datagram; returns the HIL_ACTUATOR_CONTROLS in it (or None).
        ``idle``: a wait with nothing in flight (held, no FC yet): no busy-polling, and not counted
        as a wait that polling failed to shorten."""
        sock = self.sock
        if self._delayed:
            self._flush_delayed()
            timeout = min(timeout, max(0.0, min(d[0] for d in self._delayed) - time.perf_counter())) \
                if self._delayed else timeout
        if not idle:  # busy-poll briefly (simlink.runtime.Spin): a blocking wake-up costs ~35 µs each way
            got = self.spin.poll(self._try_recv, timeout)
            if got is not None:
                return self._received(*got)
        try:
            r, _, _ = select.select((sock,), (), (), max(0.0, timeout))
        except InterruptedError:
            return None
        if not r:
            return None
        got = self._read()
        return None if got is None else self._received(*got)

    def _received(self, n: int, addr):
        """The datagram of n bytes in the receive buffer, from addr: the FC's every-frame answer
        read by the compiled reader, anything else by ``_datagram``; returns the
        HIL_ACTUATOR_CONTROLS in it (an :class:`simlink.codec.Actuators`) or None."""
        t = self._read_act(self._rbuf_u8, n, ACT_ID, ACT_CRC, self._act)
        if t < 0:
            return self._datagram(bytes(self._rbuf[:n]), addr)
        self.stats.rx += 1
        c = self._act.tolist()
        return self._answer_from(Actuators(t, c[:16], int(c[16]), int(c[17])), addr)

    def _try_recv(self):
        """(n, address) of one datagram, its n bytes in the receive buffer, if one is waiting, else None
        (asked with ``simlink.udp.poll_ready`` first: for busy-polling)."""
        return self._read() if self._ready(0) else None

    def _read(self):
        """(n, address) of one datagram, its n bytes received into the reused buffer, or None
        (non-blocking: nothing there, or an ICMP error from an earlier send); after select said
        the socket is readable."""
        try:
            return self.sock.recvfrom_into(self._rbuf)
        except OSError:
            return None
