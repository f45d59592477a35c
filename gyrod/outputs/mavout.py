"""MAVLink output: compensated gyro samples as HIGHRES_IMU, plus HEARTBEAT and
NAMED_VALUE_FLOAT diagnostics, over UDP, never blocking the caller.

Speed: the daemon sends 1,000-4,000 HIGHRES_IMU/s.  :class:`MavlinkSink` encodes them with
the compiled encoder (:class:`gyrod.hotpath.mavlink_host.HighresImuEncoder`, bit-exact
against pymavlink's ``pack``, signed or not: ``tests/test_hotpath_mavlink.py``; ~1-2 us per
frame against pymavlink's 6-8), and NAMED_VALUE_FLOAT diagnostics with its sibling kernel, a
set of values in one call and one datagram (:meth:`MavlinkSink.send_named_floats`); the rare
messages (HEARTBEAT, STATUSTEXT) go through one long-lived pymavlink encoder.  All share the
sequence number and the signing timestamp, handed over at every switch to pymavlink.  :func:`encode_highres_imu` is the
pymavlink reference of the same bytes.  A connected non-blocking socket sends (~4 us per
``send`` on a warm cache).  Several frames may share one UDP datagram
(``frames_per_datagram``), as ArduPilot and mavlink-router do; pymavlink, MAVProxy and
QGroundControl parse such datagrams as a byte stream.

A sample MAVLink cannot carry (``t_us`` < 0, or a finite rate beyond float32) is dropped and
counted (``counters.unencodable``, logged once); the samples around it go out.

Never blocking: the socket is non-blocking; a send that fails with ECONNREFUSED, ENOBUFS,
EAGAIN and the like (peer gone, queue full) drops that datagram, and its messages are
counted in ``counters.dropped``.

Diagnostics rate: :meth:`MavlinkSink.send_named_floats` (and ``send_named_float``, one value)
itself limits each name to ``named_float_max_hz`` (10 Hz by default); values above that rate
are not sent and are counted in ``counters.rate_limited``.  HEARTBEAT is the caller's to send at 1 Hz.

Signing: with ``signing_key`` (32 bytes, :func:`gyrod.mavlink.signing.load_key`) every frame is
MAVLink 2 signed (13-byte signature block, timestamps from the wall clock, link ``link_id``).
"""

from __future__ import annotations

import enum
import errno
import logging
import socket
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.errors import ConfigError, DeviceError
from gyrod.hotpath.mavlink_host import HighresImuEncoder, named_float_names
from gyrod.hotpath.mavlink_kernel import EncState
from gyrod.mavlink import dialect as mav
from gyrod.mavlink.signing import setup_outgoing
from gyrod.samples import SampleFlag

_GYRO_BITS = np.array(
    [int(mav.HighresImuUpdated.XGYRO), int(mav.HighresImuUpdated.YGYRO),
     int(mav.HighresImuUpdated.ZGYRO)], np.int64
)
log = logging.getLogger("gyrod.mavout")
_TEMP_BIT = int(mav.HighresImuUpdated.TEMPERATURE)
_TEMP_VALID = int(SampleFlag.TEMP_VALID)
ROWS_TEMP_MASK = _TEMP_VALID  #: the temperature goes out where an input row is flagged TEMP_VALID
_DROP_ERRNOS = frozenset(
    {errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN, errno.EWOULDBLOCK, errno.EHOSTUNREACH,
     errno.ENETUNREACH, errno.EHOSTDOWN, errno.ENETDOWN}
)


def encode_highres_imu(
    enc: Any,
    t_us: npt.ArrayLike,
    rate_rad_s: npt.ArrayLike,
    temp_c: npt.ArrayLike | None,
    temp_valid: npt.ArrayLike | None,
    *,
    imu_id: int = 0,
) -> tuple[bytes, npt.NDArray[np.intp]]:
    """Encode n HIGHRES_IMU MAVLink 2 frames with the pymavlink encoder ``enc`` (its
    system/component ids, sequence number, which advances by n, and signing state: signed
    when ``enc.signing.sign_outgoing``).

    ``t_us`` sensor time (us) -> ``time_usec``; ``rate_rad_s`` (n, 3) -> x/y/zgyro (rad/s);
    an axis that is not finite is sent as 0 with its ``fields_updated`` bit cleared;
    ``temp_c`` (deg C) is sent, with bit 0x1000, only where ``temp_valid`` and finite.
    Returns the frames back to back and the
    end offset of each frame in that buffer.

    pymavlink's bytes of the field mapping: the test oracle of the compiled encoder
    (:class:`gyrod.hotpath.mavlink_host.HighresImuEncoder`), which is the one implementation
    the sink sends with.
    """
    t = np.asarray(t_us, np.int64)
    r = np.asarray(rate_rad_s, np.float64).reshape(-1, 3)
    n = t.shape[0]
    finite = np.isfinite(r)
    gyro = np.where(finite, r, 0.0)
    fu = (finite * _GYRO_BITS[None, :]).sum(axis=1)
    if temp_c is not None:
        tc = np.asarray(temp_c, np.float64)
        ok = np.isfinite(tc)
        if temp_valid is not None:
            ok &= np.asarray(temp_valid, bool)
        temp = np.where(ok, tc, 0.0)
        fu = fu | np.where(ok, _TEMP_BIT, 0)
    else:
        temp = np.zeros(n)
    encode = enc.highres_imu_encode
    frames: list[bytes] = []
    for ti, (x, y, z), tp, f in zip(
        t.tolist(), gyro.tolist(), temp.tolist(), fu.tolist(), strict=True
    ):
        frames.append(encode(ti, 0, 0, 0, x, y, z, 0, 0, 0, 0, 0, 0, tp, f, imu_id).pack(enc))
        enc.seq = (enc.seq + 1) % 256
    ends = np.cumsum([len(f) for f in frames], dtype=np.intp)
    return b"".join(frames), ends


class SinkState(enum.Enum):
    """What gyrod reports in its HEARTBEAT."""

    BOOT = mav.MavState.BOOT  #: identifying the filter, output not yet compensated
    ACTIVE = mav.MavState.ACTIVE  #: compensated output flowing
    CRITICAL = mav.MavState.CRITICAL  #: input lost or failing


@dataclass
class SinkCounters:
    sent: int = 0  #: messages handed to the kernel
    dropped: int = 0  #: messages dropped because the send failed (peer unreachable / slow)
    datagrams: int = 0  #: datagrams sent
    rate_limited: int = 0  #: NAMED_VALUE_FLOAT calls not sent (over the per-name rate)
    #: samples MAVLink cannot carry (t_us < 0, a rate beyond float32), NAMED_VALUE_FLOAT values
    #: beyond float32: not sent
    unencodable: int = 0
    bytes_sent: int = 0


@dataclass(frozen=True)
class CompiledOutput:
    """A :class:`MavlinkSink` as a compiled caller sends on it (:meth:`MavlinkSink.compiled_output`):
    its HIGHRES_IMU ``encoder`` (the caller encodes rows into its ``out`` with temp mask
    :data:`ROWS_TEMP_MASK`), the connected datagram socket's descriptor ``fd``,
    ``frames_per_datagram``, the sink's ``counters`` (the caller adds what it sent itself),
    and the sink's rules: ``send(data, n)`` (one datagram of n messages, counted or dropped),
    ``dropped(n, error)`` (n messages lost to an ``OSError``: counted, logged once per errno),
    ``send_rows(t_us, rate_rad_s, temp_c, flags, encoded)`` (encode and send, a sample MAVLink
    cannot carry dropped and counted)."""

    encoder: HighresImuEncoder
    fd: int
    frames_per_datagram: int
    counters: SinkCounters
    send: Callable[[bytes | memoryview, int], bool]
    dropped: Callable[[int, OSError], None]
    send_rows: Callable[[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64],
                         npt.NDArray[np.uint32], bool], int]


def _parse_udp_url(url: str) -> tuple[str, int]:
    rest = url
    for prefix in ("udpout:", "udp://"):
        if url.startswith(prefix):
            rest = url[len(prefix):]
            break
    else:
        if ":" in url and url.split(":", 1)[0] in ("udp", "udpin", "tcp", "tcpin", "serial"):
            raise ConfigError(
                f"MAVLink output {url!r}: only udpout:HOST:PORT is supported "
                "(use a MAVLink router for serial or TCP)"
            )
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"MAVLink output {url!r}: want udpout:HOST:PORT")
    return host, int(port)


class MavlinkSink:
    """Sends gyrod's output as MAVLink 2 to ``url`` (``udpout:HOST:PORT``).

    ``system_id`` / ``component_id`` are ours (component 200 = MAV_COMP_ID_IMU); ``imu_id``
    goes into HIGHRES_IMU's ``id``.  ``frames_per_datagram`` > 1 packs that many
    HIGHRES_IMU frames into one datagram (fewer syscalls; a lost datagram loses them all).
    """

    def __init__(
        self,
        url: str,
        system_id: int = 1,
        component_id: int = 200,
        imu_id: int = 0,
        *,
        frames_per_datagram: int = 1,
        named_float_max_hz: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        if not 1 <= system_id <= 255 or not 0 <= component_id <= 255 or not 0 <= imu_id <= 255:
            raise ConfigError("MAVLink ids out of range (system 1..255, component/imu 0..255)")
        if frames_per_datagram < 1:
            raise ConfigError("frames_per_datagram must be at least 1")
        self.url = url
        self.system_id = system_id
        self.component_id = component_id
        self.imu_id = imu_id
        self.frames_per_datagram = frames_per_datagram
        self.counters = SinkCounters()
        self._min_named_interval_s = 1.0 / named_float_max_hz if named_float_max_hz > 0 else 0.0
        self._clock = clock
        self._named_last: dict[str, float] = {}  #: when each name was last sent
        #: the encoded names (uint8 (k, 10)) of each name set send_named_floats has seen
        self._named_sets: dict[tuple[str, ...], npt.NDArray[np.uint8]] = {}
        self._said_named_unencodable = False
        self._statustext_id = 0
        self._logged_errnos: set[int | None] = set()
        self._enc = mav.common.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.signed = signing_key is not None
        if signing_key is not None:
            setup_outgoing(self._enc, signing_key, link_id)
        self._hi = HighresImuEncoder(system_id, component_id, imu_id, signing_key=signing_key, link_id=link_id,
                                     timestamp=int(self._enc.signing.timestamp), seq=0)
        self._said_unencodable = False
        host, port = _parse_udp_url(url)
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.setblocking(False)
            self._sock.connect((host, port))
        except OSError as e:
            raise DeviceError(f"cannot open MAVLink output {url!r}: {e}") from None

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> MavlinkSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _send(self, data: bytes | memoryview, n_messages: int) -> bool:
        try:
            self._sock.send(data)
        except OSError as e:
            self._dropped(n_messages, e)
            return False
        self.counters.sent += n_messages
        self.counters.datagrams += 1
        self.counters.bytes_sent += len(data)
        return True

    def _dropped(self, n_messages: int, e: OSError) -> None:
        # never fatal: an unreachable, refused, filtered or misconfigured peer costs the
        # datagram (counted), not the input; unexpected errnos are logged once each
        self.counters.dropped += n_messages
        if e.errno not in _DROP_ERRNOS and e.errno not in self._logged_errnos:
            self._logged_errnos.add(e.errno)
            log.warning("MAVLink output %s: %s; dropping (counted) and carrying on", self.url, e)

    def compiled_output(self) -> CompiledOutput:
        """The sink as a compiled caller sends on it (:class:`CompiledOutput`;
        :class:`gyrod.compiled_path.rows_host.HighresOutput`)."""
        return CompiledOutput(self._hi, self._sock.fileno(), self.frames_per_datagram, self.counters, self._send,
                              self._dropped, self._send_rows)

    def _send_message(self, msg: object) -> bool:
        """One rare message through pymavlink's encoder, which takes over the sequence number
        and signing timestamp from the compiled HIGHRES_IMU encoder and hands them back."""
        enc, st = self._enc, self._hi.state
        enc.seq = int(st[EncState.SEQ])
        if self.signed:
            enc.signing.timestamp = int(st[EncState.SIGN_TS])
        data = msg.pack(enc)  # type: ignore[attr-defined]
        enc.seq = (enc.seq + 1) % 256  # pymavlink's send() does this, pack() not
        st[EncState.SEQ] = enc.seq
        if self.signed:
            st[EncState.SIGN_TS] = int(enc.signing.timestamp)
        return self._send(data, 1)

    def send_samples(
        self,
        t_us: npt.ArrayLike,
        rate_rad_s: npt.ArrayLike,
        temp_c: npt.ArrayLike | None = None,
        flags: npt.ArrayLike | None = None,
    ) -> int:
        """One HIGHRES_IMU per sample: ``time_usec`` = sensor time ``t_us``, x/y/zgyro in
        rad/s.  The temperature bit is set where ``temp_c`` is finite and (when ``flags``
        is given) the sample has ``TEMP_VALID``.  Returns the number of messages sent."""
        t = np.ascontiguousarray(t_us, np.int64)
        n = t.shape[0]
        if n == 0:
            return 0
        r = np.ascontiguousarray(rate_rad_s, np.float64).reshape(n, 3)
        tc = np.full(n, np.nan) if temp_c is None else np.ascontiguousarray(temp_c, np.float64)
        if flags is None:
            fl, mask = np.zeros(n, np.uint32), 0
        else:
            fl, mask = np.ascontiguousarray(flags, np.uint32), _TEMP_VALID
        return self._encode_send(t, r, tc, fl, mask, n)

    def _encode_send(self, t: npt.NDArray[np.int64], r: npt.NDArray[np.float64], tc: npt.NDArray[np.float64],
                     fl: npt.NDArray[np.uint32], mask: int, n: int, encoded: bool = False) -> int:
        """Encode and send samples 0..n-1 (``encoded``: the encoder holds their frames
        already, up to its ``FIRST_BAD``); a sample MAVLink cannot carry is dropped and
        counted, and encoding goes on after it.  Returns the messages sent."""
        hi = self._hi
        sent = 0
        i = 0
        while i < n:
            if i == 0 and encoded:
                bad = int(hi.state[EncState.FIRST_BAD])
            else:
                ti, ri, tci, fli = (t, r, tc, fl) if i == 0 else (t[i:], r[i:], tc[i:], fl[i:])
                _, bad = hi.encode_rows(ti, ri, tci, fli, mask)
            sent += self._send_frames(hi.out, hi.ends, n - i if bad < 0 else bad)
            if bad < 0:
                break
            self.counters.unencodable += 1
            if not self._said_unencodable:
                self._said_unencodable = True
                log.warning("MAVLink output %s: a sample MAVLink cannot carry (t_us %d; time_usec >= 0, rates "
                            "within float32): dropped and counted, and so is every later one", self.url,
                            int(t[i + bad]))
            i += bad + 1
        return sent

    def _send_rows(self, t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64],
                   temp_c: npt.NDArray[np.float64], flags: npt.NDArray[np.uint32], encoded: bool) -> int:
        """:class:`CompiledOutput`'s ``send_rows``: :meth:`send_samples` for rows the caller
        guarantees (C-contiguous, int64 / float64 (n, 3) / float64 / uint32 ``SampleFlag``, one
        length), the same bytes without the conversions; ``encoded``: the encoder holds their
        frames already (its last encode, of these rows, up to its ``FIRST_BAD``)."""
        n = t_us.shape[0]
        return self._encode_send(t_us, rate_rad_s, temp_c, flags, _TEMP_VALID, n, encoded=encoded) if n else 0

    def _send_frames(self, out: npt.NDArray[np.uint8], ends: npt.NDArray[np.int64], n: int) -> int:
        """Send frames 0..n-1 of ``out`` (frame k ends at ``ends[k]``), ``frames_per_datagram``
        to a datagram; returns the frames sent."""
        if n == 0:
            return 0
        view = out.data  # a memoryview of the frames
        k = self.frames_per_datagram
        if n <= k:
            return n if self._send(view[: int(ends[n - 1])], n) else 0
        sent = 0
        e = ends[:n].tolist()
        for a in range(0, n, k):
            b = min(a + k, n)
            if self._send(view[(e[a - 1] if a else 0) : e[b - 1]], b - a):
                sent += b - a
        return sent

    def send_heartbeat(self, state: SinkState) -> bool:
        """HEARTBEAT: type MAV_TYPE_IMU (40), autopilot MAV_AUTOPILOT_INVALID, system
        status from ``state``.  Send it at 1 Hz."""
        msg = self._enc.heartbeat_encode(
            int(mav.MavType.IMU), int(mav.MavAutopilot.INVALID), 0, 0, int(state.value)
        )
        return self._send_message(msg)

    def send_statustext(self, severity: int, text: str) -> bool:
        """STATUSTEXT: ``severity`` a MAV_SEVERITY value (4 warning, 5 notice, 6 info),
        ``text`` ASCII; longer than 50 characters it goes out as chunks of 50 that share one
        non-zero ``id`` (``chunk_seq`` 0, 1, ...), as MAVLink 2 specifies.  A receiver takes a
        chunk holding a null as the last one, so a text of exactly 50 x k characters (k >= 2)
        ends with an empty chunk.  True when every chunk was sent."""
        raw = text.encode("ascii", errors="replace")
        chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)] or [b""]
        if len(chunks) > 1 and len(chunks[-1]) == 50:
            chunks.append(b"")  # the terminating null
        self._statustext_id = self._statustext_id % 65535 + 1
        msg_id = self._statustext_id if len(chunks) > 1 else 0
        ok = True
        for k, c in enumerate(chunks):
            msg = self._enc.statustext_encode(int(severity), c, msg_id, k)
            ok = self._send_message(msg) and ok
        return ok

    def send_named_float(self, name: str, value: float, time_boot_ms: int) -> bool:
        """NAMED_VALUE_FLOAT ``name`` (ASCII, at most 10 characters) = ``value``;
        ``time_boot_ms`` is the daemon's uptime in ms.  At most ``named_float_max_hz`` per
        name: calls above that rate return False and count in ``rate_limited``.  One value
        of :meth:`send_named_floats`; True when it was sent."""
        return self.send_named_floats({name: value}, time_boot_ms) == 1

    def send_named_floats(self, values: Mapping[str, float], time_boot_ms: int) -> int:
        """NAMED_VALUE_FLOAT ``name`` = ``value`` for every item of ``values``, in its order,
        each as :meth:`send_named_float` would send it (a name that is not 1-10 ASCII
        characters: ConfigError, before anything is sent; at most ``named_float_max_hz`` per
        name, the others counted in ``rate_limited``; a value that is not finite sent as NaN;
        one beyond float32, which MAVLink cannot carry, dropped and counted in
        ``unencodable``), but encoded in one compiled call and sent in ONE datagram (a
        failed send drops, and counts, them all).  Returns the number of values sent.

        The names are encoded once per name set (the daemon sends the same set 10 times a
        second); a set of more than ~1500 values does not fit a UDP datagram."""
        key = tuple(values)
        names = self._named_sets.get(key)
        if names is None:
            names = self._named_set(key)
        k = len(key)
        if k == 0:
            return 0
        now = self._clock()
        thr = self._min_named_interval_s - 1e-6
        last = self._named_last
        ok = [(t := last.get(name)) is None or now - t >= thr for name in key]
        vals = np.fromiter(values.values(), np.float64, k)
        limited = k - sum(ok)
        if limited:
            self.counters.rate_limited += limited
            if limited == k:
                return 0
            keep = np.array(ok, np.bool_)
            names, vals = names[keep], vals[keep]
        last.update((name, now) for name, o in zip(key, ok, strict=True) if o)
        return self._encode_send_named(names, vals, int(time_boot_ms) & 0xFFFFFFFF)

    def _named_set(self, key: tuple[str, ...]) -> npt.NDArray[np.uint8]:
        """The encoded names of a name set not seen before (cached; the cache is bounded)."""
        try:
            names = named_float_names(key)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        if len(self._named_sets) >= _NAMED_SETS_CACHED:
            self._named_sets.clear()
        self._named_sets[key] = names
        return names

    def _encode_send_named(self, names: npt.NDArray[np.uint8], vals: npt.NDArray[np.float64], ms: int) -> int:
        """Encode NAMED_VALUE_FLOAT ``names[i]`` = ``vals[i]`` and send the frames as one
        datagram; a value beyond float32 is dropped and counted.  Returns the values sent."""
        hi = self._hi
        k = vals.shape[0]
        nbytes, bad = hi.encode_named_floats(names, vals, ms)
        if bad < 0:  # the usual case: every value encoded
            return k if self._send(hi.named_out.data[:nbytes], k) else 0
        parts: list[bytes] = []
        n = 0
        i = 0
        while True:  # rare: skip each value MAVLink cannot carry, encode on after it
            parts.append(hi.named_out[:nbytes].tobytes())
            if bad < 0:
                n += k - i
                break
            n += bad
            self.counters.unencodable += 1
            if not self._said_named_unencodable:
                self._said_named_unencodable = True
                log.warning("MAVLink output %s: NAMED_VALUE_FLOAT %s = %r is beyond float32: dropped and counted, "
                            "and so is every later one", self.url, bytes(names[i + bad]).rstrip(b"\0").decode(),
                            float(vals[i + bad]))
            i += bad + 1
            if i >= k:
                break
            nbytes, bad = hi.encode_named_floats(names[i:], vals[i:], ms)
        if n == 0:
            return 0
        return n if self._send(b"".join(parts), n) else 0


#: name sets :meth:`MavlinkSink.send_named_floats` keeps encoded (the daemon uses one)
_NAMED_SETS_CACHED = 64
