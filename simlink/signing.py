"""MAVLink 2 message signing for the FC's ground links and the ground tools.

Key file (``--signing-key FILE``): 32 raw bytes, or 64 hexadecimal characters, or any other
text, taken as a passphrase and hashed with SHA-256 to the 32-byte key (the way MAVProxy's
``signing setup`` and QGroundControl derive a key from a passphrase).

With a key, the FC signs everything it sends and accepts from the ground only messages signed
with that key; unsigned or wrongly signed messages are rejected and counted.  Unsigned
HEARTBEAT and RADIO_STATUS are still accepted (a GCS without the key may be seen), but it can
command nothing.
"""
from __future__ import annotations

import hashlib
import os
import string
import time
import types
from pathlib import Path

from simlink import mavlink

ALLOWED_UNSIGNED = frozenset((mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS))
_EPOCH_2015 = 1420070400.0


class SigningKeyError(ValueError):
    """A signing key file that cannot be used; the message names the file."""


def load_signing_key(path: str | os.PathLike) -> bytes:
    """The 32-byte key from a key file (see the module docstring)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise SigningKeyError(f"{p}: cannot read the signing key ({e.strerror})") from None
    if len(raw) == 32 and not all(chr(b) in string.printable for b in raw):
        return raw
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(f"{p}: not 32 raw bytes, hexadecimal or a text passphrase") from None
    if not text:
        raise SigningKeyError(f"{p}: the signing key file is empty")
    if len(text) == 64 and all(c in string.hexdigits for c in text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp(now: float | None = None) -> int:
    """MAVLink signing timestamp: 10 µs units since 2015-01-01 00:00 UTC."""
    return int(((time.time() if now is None else now) - _EPOCH_2015) * 1e5)


def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """pymavlink's check, with the signature verified *before* the stream's timestamp is
    advanced: pymavlink advances it first, so a sender without the key could push a stream's
    timestamp into the future and lock the real client (same link id and ids) out."""
    h = hashlib.sha256()
    h.update(self.signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
    timestamp = tlow + (thigh << 32)
    stream = (msgbuf[-13], src_system, src_component)
    last = self.signing.stream_timestamps.get(stream)
    if last is not None:
        if timestamp <= last:  # a replay, or out of order
            return False
    elif timestamp + 6000 * 1000 < self.signing.timestamp:  # a new stream more than a minute old
        return False
    self.signing.stream_timestamps[stream] = timestamp
    self.signing.timestamp = max(self.signing.timestamp, timestamp)
    return True


def enable(tx_mav, rx_mav, key: bytes, link_id: int = 0) -> None:
    """Sign what ``tx_mav`` packs; make ``rx_mav`` accept only signed messages (but ALLOWED_UNSIGNED)."""
    tx_mav.signing.secret_key = key
    tx_mav.signing.sign_outgoing = True
    tx_mav.signing.link_id = link_id & 0xFF
    tx_mav.signing.timestamp = signing_timestamp()
    rx_mav.signing.secret_key = key
    rx_mav.signing.sign_outgoing = False
    rx_mav.signing.timestamp = signing_timestamp()
    rx_mav.signing.allow_unsigned_callback = lambda mav, msg_id: msg_id in ALLOWED_UNSIGNED
    rx_mav.check_signature = types.MethodType(_check_signature, rx_mav)


def rejected(rx_mav) -> int:
    """How many incoming messages ``rx_mav`` refused for their signature (missing or wrong)."""
    s = rx_mav.signing
    return s.reject_count + (s.badsig_count if s.allow_unsigned_callback is None else 0)
