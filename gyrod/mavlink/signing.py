"""MAVLink 2 message signing: the key file, outgoing signing, and a verifier for input.

Key file (``--signing-key FILE``): exactly 32 bytes are taken as the raw secret key;
anything else is a passphrase (surrounding whitespace and the trailing newline stripped,
UTF-8) hashed with SHA-256, as MAVProxy's ``signing setup PASSPHRASE`` does.  A key file
that group or others may read (or write) is refused with :class:`ConfigError`, as is an
empty one.

Outgoing: :func:`setup_outgoing` turns on signing in a pymavlink encoder
(``MAVLink.signing``), so every ``pack`` appends the 13-byte signature block (link id,
48-bit timestamp in 10 us units since 2015-01-01 UTC, 6 signature bytes).

Incoming: :class:`SignatureGuard` checks every frame *before* pymavlink sees it and
passes on only the bytes of frames it accepts.  It exists because pymavlink 2.4.50
records a stream's timestamp before it compares the signature (its
``check_signature``), so one forged packet with a far-future timestamp makes it reject
the genuine stream from then on (``docs/operations.md``, security).  Here a stream's
timestamp is learned only from a packet whose signature checked out.

Checks, per MAVLink 2 (https://mavlink.io/en/guide/message_signing.html):

1. the frame is well formed (magic, length, CRC with the message's CRC_EXTRA); bytes that
   do not form a frame are skipped one at a time and counted in ``junk_bytes``;
2. unsigned frames (MAVLink 1, or MAVLink 2 without the signed flag) are rejected
   (``unsigned``) unless ``allow_unsigned``;
3. timestamp: for a known stream ``(link_id, system, component)`` it must be newer than
   the newest accepted one; a new stream may be at most 60 s behind the guard's clock
   (wall clock at start, advanced by accepted packets); else ``replayed``;
4. signature ``sha256(key + header + payload + crc + link_id + timestamp)[:6]`` compared
   in constant time; else ``bad_signature``;
5. only then: the stream's timestamp and the guard's clock advance; ``accepted``.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import struct
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from gyrod.errors import ConfigError

KEY_LEN = 32
#: 2015-01-01T00:00:00Z, the origin of MAVLink signing timestamps
EPOCH_2015_S = 1_420_070_400
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us units
#: a new stream's timestamp may be this far behind ours (1 minute, as the spec and pymavlink)
NEW_STREAM_WINDOW = 60 * TIMESTAMP_UNITS_PER_S
MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01
HEADER_V2 = 10
HEADER_V1 = 6
SIGNATURE_BLOCK = 13
MAX_FRAME = HEADER_V2 + 255 + 2 + SIGNATURE_BLOCK


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy derives from a passphrase: SHA-256 of its UTF-8 bytes."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_key(path: str | Path) -> bytes:
    """Read a signing key file (see the module docstring).  Raises :class:`ConfigError`
    naming the file when it cannot be read, is empty, or is readable or writable by group
    or others (``chmod 600 FILE``)."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as e:
        raise ConfigError(f"signing_key {p}: cannot open: {e.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"signing_key {p}: not a regular file")
        if st.st_mode & 0o077:
            raise ConfigError(f"signing_key {p}: readable or writable by group or others "
                              f"(mode {stat.S_IMODE(st.st_mode):04o}); run chmod 600 {p}")
        data = os.read(fd, 4096)
    finally:
        os.close(fd)
    if len(data) == KEY_LEN:
        return data
    try:
        text = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise ConfigError(f"signing_key {p}: neither 32 raw bytes nor a UTF-8 passphrase "
                          f"({len(data)} bytes)") from None
    if not text:
        raise ConfigError(f"signing_key {p}: empty")
    return key_from_passphrase(text)


def now_timestamp(clock: Callable[[], float] = time.time) -> int:
    """The signing timestamp of wall-clock ``clock()`` (10 us units since 2015-01-01)."""
    return int((max(clock(), EPOCH_2015_S) - EPOCH_2015_S) * TIMESTAMP_UNITS_PER_S)


def setup_outgoing(encoder: Any, key: bytes, link_id: int = 0,
                   clock: Callable[[], float] = time.time) -> None:
    """Make pymavlink ``encoder`` (a ``MAVLink`` object) sign every frame it packs with
    ``key`` on ``link_id`` (0..255), timestamps from the wall clock on (pymavlink then adds
    one per packet).  It does not make the encoder check incoming signatures: leave that
    to :class:`SignatureGuard`."""
    if len(key) != KEY_LEN:
        raise ConfigError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    if not 0 <= link_id <= 255:
        raise ConfigError(f"signing link_id must be 0..255, got {link_id}")
    s = encoder.signing
    s.secret_key = key
    s.sign_outgoing = True
    s.link_id = link_id
    s.timestamp = max(int(s.timestamp), now_timestamp(clock))


def frame_signature(key: bytes, frame_to_timestamp: bytes | memoryview) -> bytes:
    """The 6 signature bytes of a frame: SHA-256 over the key and the frame from its magic
    byte up to and including the 6-byte timestamp, first 6 bytes."""
    return hashlib.sha256(key + bytes(frame_to_timestamp)).digest()[:6]


@dataclass(slots=True)
class SignCounters:
    """What a :class:`SignatureGuard` did with each frame (frames unless said otherwise)."""

    accepted: int = 0  #: signed, timestamp fresh, signature good
    unsigned: int = 0  #: rejected: no signature (unless allow_unsigned: then passed and counted)
    bad_signature: int = 0  #: rejected: signature wrong (wrong key or altered)
    replayed: int = 0  #: rejected: timestamp not newer than the stream's, or a stale new stream
    junk_bytes: int = 0  #: bytes that did not form a well-formed frame (bytes)

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def _crc_extras() -> dict[int, int]:
    from gyrod.mavlink import dialect as mav  # noqa: PLC0415

    return {msg_id: cls.crc_extra for msg_id, cls in mav.mavutil.mavlink.mavlink_map.items()}


def _x25(data: bytes | memoryview) -> int:
    from gyrod.mavlink import dialect as mav  # noqa: PLC0415

    return int(mav.common.x25crc(bytes(data)).crc)


class SignatureGuard:
    """Verifies MAVLink 2 signatures of raw link bytes before they are parsed.

    ``filter(data)`` returns the bytes of the frames accepted, in order; on a stream
    transport (TCP, serial) an incomplete frame at the end is held for the next call, on
    a datagram transport (``datagram=True``) it is junk.  ``clock`` is the wall clock the
    guard's own timestamp starts from (tests pass a fixed one)."""

    def __init__(self, key: bytes, *, allow_unsigned: bool = False,
                 clock: Callable[[], float] = time.time) -> None:
        if len(key) != KEY_LEN:
            raise ConfigError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
        self._key = key
        self.allow_unsigned = allow_unsigned
        self.counters = SignCounters()
        self.timestamp = now_timestamp(clock)
        self.streams: dict[tuple[int, int, int], int] = {}
        self._crc_extra = _crc_extras()
        self._pending = b""

    def filter(self, data: bytes, *, datagram: bool = False) -> bytes:
        buf = self._pending + data if self._pending else data
        self._pending = b""
        out: list[bytes] = []
        c = self.counters
        i, n = 0, len(buf)
        while i < n:
            b0 = buf[i]
            if b0 not in (MAGIC_V1, MAGIC_V2):
                j = _next_magic(buf, i + 1)
                c.junk_bytes += j - i
                i = j
                continue
            if n - i < 3:
                break
            plen = buf[i + 1]
            if b0 == MAGIC_V2:
                signed = bool(buf[i + 2] & IFLAG_SIGNED)
                body_end = i + HEADER_V2 + plen
                end = body_end + 2 + (SIGNATURE_BLOCK if signed else 0)
            else:
                signed = False
                body_end = i + HEADER_V1 + plen
                end = body_end + 2
            if end > n:
                break
            frame = buf[i:end]
            verdict = self._check(frame, b0, body_end - i, signed)
            if verdict is None:  # not a frame: skip the magic byte, look again
                c.junk_bytes += 1
                i += 1
                continue
            if verdict:
                out.append(frame)
            i = end
        if i < n:
            if datagram:
                c.junk_bytes += n - i
            else:
                self._pending = bytes(buf[i:])
        return b"".join(out)

    def _check(self, frame: bytes, magic: int, body_len: int, signed: bool) -> bool | None:
        """True: accept; False: a well-formed frame rejected (counted); None: not a frame."""
        c = self.counters
        if magic == MAGIC_V2:
            msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
            sysid, compid = frame[5], frame[6]
        else:
            msg_id, sysid, compid = frame[5], frame[3], frame[4]
        extra = self._crc_extra.get(msg_id)
        if extra is not None:
            (crc,) = struct.unpack_from("<H", frame, body_len)
            if _x25(frame[1:body_len] + bytes((extra,))) != crc:
                return None
        elif not signed:
            return None  # unknown message, unsigned: cannot tell it from noise
        if not signed:
            c.unsigned += 1
            return self.allow_unsigned
        sig_at = len(frame) - SIGNATURE_BLOCK
        link_id = frame[sig_at]
        ts = int.from_bytes(frame[sig_at + 1:sig_at + 7], "little")
        stream = (link_id, sysid, compid)
        last = self.streams.get(stream)
        if (last is not None and ts <= last) or (last is None and ts + NEW_STREAM_WINDOW < self.timestamp):
            c.replayed += 1
            return False
        if not hmac.compare_digest(frame_signature(self._key, frame[:sig_at + 7]), frame[sig_at + 7:]):
            if extra is None:
                return None
            c.bad_signature += 1
            return False
        # only a packet whose signature checked out teaches us a timestamp
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        c.accepted += 1
        return True


def _next_magic(buf: bytes, start: int) -> int:
    a, b = buf.find(b"\xfd", start), buf.find(b"\xfe", start)
    found = [x for x in (a, b) if x >= 0]
    return min(found) if found else len(buf)
