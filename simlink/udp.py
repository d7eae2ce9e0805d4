"""UDP link helpers of both processes: the socket set-up and one set of link statistics."""
from __future__ import annotations

import select
import socket
from typing import Callable

RCVBUF = 1 << 20  # bytes: a burst from a ground peer (a parameter upload, a fuzzer) is not dropped


def udp_socket(bind: tuple[str, int], rcvbuf: int = RCVBUF) -> socket.socket:
    """A non-blocking UDP socket bound to ``bind`` (host, port; port 0 = any free port).
    Raises OSError (EADDRINUSE, EADDRNOTAVAIL, …) if it cannot bind."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        s.bind(bind)
    except OSError:
        s.close()
        raise
    s.setblocking(False)
    return s


def poll_ready(sock: socket.socket) -> Callable[[int], list]:
    """``ready(0)``: a non-empty list if a datagram (or an error) waits on ``sock``, at once.
    Busy-polling asks this before ``recvfrom``: poll(2) neither raises when nothing is there nor
    takes the socket's receive lock, which the peer's ``sendto`` needs to deliver."""
    poller = select.poll()
    poller.register(sock, select.POLLIN)
    return poller.poll


class LinkStats:
    """Counters of one link (datagrams unless said).

    rx, tx: received / sent; rx_bad: malformed (bad CRC, truncated, unknown id); rx_foreign: valid
    but from a sender this link does not serve; rx_ignored: messages addressed to another system;
    rx_unsigned: refused for a missing or wrong signature; rx_stale: frames overtaken on the way
    or held back; tx_errors: sends the kernel refused; tx_dropped: dropped on purpose by
    --link-loss; resends: frames sent again because their answer did not come."""

    __slots__ = ("rx", "rx_msgs", "rx_bad", "rx_foreign", "rx_ignored", "rx_unsigned", "rx_stale",
                 "tx", "tx_errors", "tx_dropped", "resends")

    def __init__(self) -> None:
        for k in self.__slots__:
            setattr(self, k, 0)

    @property
    def dropped(self) -> int:
        """Received datagrams this link threw away: malformed, or from a sender it does not serve."""
        return self.rx_bad + self.rx_foreign

    def __str__(self) -> str:
        """rx, malformed and tx always; the other counters where they are not zero."""
        rx = [f"{self.rx_bad} malformed"]
        for n, what in ((self.rx_foreign, "not from a served peer"),
                        (self.rx_unsigned, "refused unsigned or wrongly signed"),
                        (self.rx_ignored, "messages for others"), (self.rx_stale, "stale")):
            if n:
                rx.append(f"{n} {what}")
        tx = [f"{n} {what}" for n, what in ((self.tx_errors, "send errors"), (self.tx_dropped, "dropped by --link-loss"))
              if n]
        out = f"rx {self.rx} datagrams ({', '.join(rx)}), tx {self.tx}" + (f" ({', '.join(tx)})" if tx else "")
        return out + (f", {self.resends} frames re-sent" if self.resends else "")
