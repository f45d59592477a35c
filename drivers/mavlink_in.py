"""MAVLink gyro input: RAW_IMU, SCALED_IMU/2/3 or HIGHRES_IMU from a MAVLink link.

Decoding (:func:`imu_message_to_sample`, :func:`mark_out_of_order`) is pure; the
:class:`MavlinkDriver` owns the I/O.  Units out: time in integer microseconds of *sensor*
time, rates in rad/s, temperature in deg C (NaN when the message carries none).

Message units (MAVLink common):

* ``HIGHRES_IMU``: ``time_usec``, gyro in rad/s, ``temperature`` in deg C; an axis whose
  ``fields_updated`` gyro bit is clear is NaN (not a new value), the temperature is valid only
  with bit 0x1000.  Instance: its ``id`` field.
* ``SCALED_IMU`` / ``SCALED_IMU2`` / ``SCALED_IMU3``: ``time_boot_ms`` (x 1000 -> us), gyro in
  mrad/s, ``temperature`` in cdegC (0 = none).  Instances 0 / 1 / 2.
* ``RAW_IMU``: ``time_usec``; gyro in the units of :class:`RawImuUnits` (ArduPilot sends
  mrad/s, the default); ``temperature`` cdegC (0 = none).  Instance: its ``id`` field
  (MAVLink 2 extension; 0 when absent).

Link loss: :class:`DeviceLost` on a TCP reset or close and on a serial error.  UDP has no
connection: silence is for the caller to watch (time since the last sample).

Signing (``signing_key``): every byte received goes through
:class:`gyrod.mavlink.signing.SignatureGuard` before pymavlink parses it, so unsigned, wrongly signed
and replayed packets are rejected and counted (``unsigned``, ``bad_signature``,
``replayed``) and a stream's timestamp is learned only from a packet whose signature
checked out; our HEARTBEAT and commands are signed with the same key.

Listening address: a ``udpin:`` / ``tcpin:`` URL without a host listens on 127.0.0.1; a
wildcard host (0.0.0.0, ::) is honoured but logged once as a warning.  Nothing received
is ever used as a file path.

Size (~520 lines), kept in one module: the driver (:class:`MavlinkDriver`, about half) and the
message helpers it shares with the tlog reader (:class:`ImuSource`, :class:`MessageSorter`,
:class:`MavlinkCounters`) are one contract, how a RAW_IMU / SCALED_IMU / HIGHRES_IMU becomes a
sample, and the reader imports them from here so that replay and live decode alike.
"""

from __future__ import annotations

import logging
import math
import select
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.errors import ConfigError, GyrodError
from gyrod.mavlink import dialect as mav
from gyrod.mavlink.imu import ImuMessage, ImuSource, RawImuUnits
from gyrod.mavlink.signing import SignatureGuard, setup_outgoing
from gyrod.samples import ALL_AXES, SampleBlock, SampleFlag

log = logging.getLogger("gyrod.mavlink_in")

Sample = tuple[int, tuple[float, float, float], float]

_MRAD = 1e-3
_CDEG = 1e-2
_GYRO_BITS = (
    int(mav.HighresImuUpdated.XGYRO),
    int(mav.HighresImuUpdated.YGYRO),
    int(mav.HighresImuUpdated.ZGYRO),
)
_TEMP_BIT = int(mav.HighresImuUpdated.TEMPERATURE)
_SCALED_TYPES = ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")


class DeviceLost(GyrodError):
    """The link went away while running (TCP reset or close, serial error)."""


def source_matches(msg: Any, source: ImuSource) -> bool:
    """True when ``msg`` came from the selected system and component."""
    if source.system_id is not None and msg.get_srcSystem() != source.system_id:
        return False
    return source.component_id is None or msg.get_srcComponent() == source.component_id


def message_time_us(msg: Any, source: ImuSource) -> int | None:
    """The sensor time, integer us, of a message ``source`` selects (:meth:`ImuSource.selects`):
    ``time_boot_ms`` x 1000 for SCALED_IMU/2/3, ``time_usec`` for RAW_IMU and HIGHRES_IMU;
    ``None`` for a message it does not select."""
    if not source.selects(msg.get_type(), int(getattr(msg, "id", 0)), msg.get_srcSystem(), msg.get_srcComponent()):
        return None
    if source.message is ImuMessage.SCALED_IMU:
        return int(msg.time_boot_ms) * 1000
    return int(msg.time_usec)


def imu_message_to_sample(msg: Any, source: ImuSource) -> Sample | None:
    """Decode one pymavlink message into ``(t_us, (x, y, z) rad/s, temp_c)``, or ``None``
    when it is not the selected message type, instance, system or component."""
    t_us = message_time_us(msg, source)
    if t_us is None:
        return None
    k = source.rate_scale
    x, y, z = float(msg.xgyro) * k, float(msg.ygyro) * k, float(msg.zgyro) * k
    if source.message is ImuMessage.HIGHRES_IMU:
        upd = int(msg.fields_updated)
        nan = math.nan
        x = x if upd & _GYRO_BITS[0] else nan
        y = y if upd & _GYRO_BITS[1] else nan
        z = z if upd & _GYRO_BITS[2] else nan
        temp = float(msg.temperature) if upd & _TEMP_BIT else math.nan
    else:
        raw_t = int(getattr(msg, "temperature", 0))
        temp = raw_t * _CDEG if raw_t != 0 else math.nan
    return t_us, (x, y, z), temp


def mark_out_of_order(t_us: npt.NDArray[np.int64], last_t_us: int | None) -> tuple[npt.NDArray[np.uint32], int | None]:
    """Flag samples whose time is not after the newest time seen so far (backwards or
    repeated) with ``OUT_OF_ORDER``.  Returns the flags and the new newest time."""
    flags = np.zeros(t_us.shape[0], np.uint32)
    newest = last_t_us
    for i, t in enumerate(t_us.tolist()):
        if newest is not None and t <= newest:
            flags[i] = np.uint32(SampleFlag.OUT_OF_ORDER)
        else:
            newest = t
    return flags, newest


@dataclass
class MavlinkCounters:
    """Running totals of a :class:`MavlinkDriver` (or a log reader)."""

    messages: int = 0  #: well-formed MAVLink messages decoded (any type)
    imu_samples: int = 0  #: samples of the selected source delivered (incl. out of order)
    bad_data: int = 0  #: corrupt frames: CRC errors, unknown ids, bad signatures (BAD_DATA)
    other_messages: int = 0  #: well-formed messages of other types
    wrong_source: int = 0  #: selected type but another system, component or instance
    out_of_order: int = 0  #: samples flagged OUT_OF_ORDER (time backwards or repeated)
    heartbeats_sent: int = 0
    bytes_received: int = 0
    unsigned: int = 0  #: frames rejected for having no signature (a signing key is set)
    bad_signature: int = 0  #: frames rejected for a wrong signature
    replayed: int = 0  #: frames rejected for an old (replayed) signing timestamp
    link_lost: int = 0  #: TCP / serial link losses seen (DeviceLost raised)
    time_overflow: int = 0  #: RAW_IMU dropped for a time_usec >= 2**63 (the compiled parser; pymavlink's path raises)
    streams_full: int = 0  #: signed frames rejected: the compiled parser's stream table (256) was full


#: the counters the compiled parser keeps for :class:`MavlinkCounters` (the others are the driver's)
_PARSER_COUNTED = ("messages", "imu_samples", "bad_data", "other_messages", "wrong_source", "out_of_order",
                   "bytes_received", "unsigned", "bad_signature", "replayed", "time_overflow", "streams_full")


def counted_type(msg: Any, c: MavlinkCounters, wanted: Collection[str]) -> str | None:
    """``msg``'s type when it is one of ``wanted``, else None, counted either way: a corrupt
    frame (pymavlink's BAD_DATA) under ``bad_data``, every other message under ``messages``
    and, when not wanted, ``other_messages``."""
    mtype = str(msg.get_type())
    if mtype == "BAD_DATA":
        c.bad_data += 1
        return None
    c.messages += 1
    if mtype not in wanted:
        c.other_messages += 1
        return None
    return mtype


class MessageSorter:
    """Counts messages and collects the selected IMU samples (shared with the tlog reader)."""

    def __init__(self, source: ImuSource, counters: MavlinkCounters) -> None:
        self.source = source
        self.counters = counters
        self.t: list[int] = []
        self.rate: list[tuple[float, float, float]] = []
        self.temp: list[float] = []
        self._last_t: int | None = None

    def add(self, msg: Any) -> None:
        c = self.counters
        if counted_type(msg, c, (self.source.type_name,)) is None:
            return
        s = imu_message_to_sample(msg, self.source)
        if s is None:
            c.wrong_source += 1
            return
        self.t.append(s[0])
        self.rate.append(s[1])
        self.temp.append(s[2])

    def take_block(self) -> SampleBlock:
        """The samples collected since the last call, as one block."""
        if not self.t:
            return SampleBlock.empty()
        t = np.array(self.t, np.int64)
        flags, self._last_t = mark_out_of_order(t, self._last_t)
        block = SampleBlock.build(t, np.array(self.rate, np.float64), self.temp, flags=flags, axes=self.source.axes)
        self.counters.imu_samples += len(block)
        self.counters.out_of_order += int(np.count_nonzero(flags))
        self.t, self.rate, self.temp = [], [], []
        return block


class MultiSorter:
    """:class:`MessageSorter` for several IMU instances at once (``sources``, instance i at
    position i): each message goes to the sorter of its type, instance and sender; ``counters``
    the link's totals (messages, corrupt frames, other types), :attr:`instance_counters` each
    instance's samples."""

    def __init__(self, sources: list[ImuSource], counters: MavlinkCounters) -> None:
        self.sources = list(sources)
        self.counters = counters
        self.instance_counters = [MavlinkCounters() for _ in self.sources]
        self.sorters = [MessageSorter(s, c) for s, c in zip(self.sources, self.instance_counters, strict=True)]
        self._types = {s.type_name for s in self.sources}

    @property
    def pending(self) -> int:
        """Samples collected and not yet taken, over every instance."""
        return sum(len(s.t) for s in self.sorters)

    def add(self, msg: Any) -> None:
        c = self.counters
        mtype = counted_type(msg, c, self._types)
        if mtype is None:
            return
        inst = int(getattr(msg, "id", 0))
        for sorter in self.sorters:
            if sorter.source.selects(mtype, inst, msg.get_srcSystem(), msg.get_srcComponent()):
                sorter.add(msg)
                return
        c.wrong_source += 1

    def take_blocks(self) -> list[SampleBlock]:
        """Each instance's samples since the last call (an empty block where none came)."""
        blocks = [s.take_block() for s in self.sorters]
        c = self.counters
        c.imu_samples = sum(x.imu_samples for x in self.instance_counters)
        c.out_of_order = sum(x.out_of_order for x in self.instance_counters)
        return blocks


@dataclass(frozen=True)
class CompiledLink:
    """A :class:`MavlinkDriver`'s link as a compiled caller reads it (:meth:`MavlinkDriver.compiled_link`):
    the compiled RAW_IMU ``parser`` (:class:`gyrod.hotpath.mavlink_host.RawImuParser`: the
    caller parses into its arrays), the bound datagram socket's descriptor ``fd``, and the
    driver's duties: ``peer_seen((host, port))`` for a datagram's sender, ``sync()`` after the
    parser counted (its counters into the driver's), ``duties(now)`` (``time.monotonic``
    seconds: the heartbeat and rate request when due)."""

    parser: Any
    fd: int
    peer_seen: Callable[[tuple[str, int]], None]
    sync: Callable[[], None]
    duties: Callable[[float], None]


#: receive buffer asked for on a UDP link carrying several IMU instances, bytes
MULTI_RCVBUF = 4 << 20


class MultiMavlinkDriver:
    """Several IMU instances (``sources``) from one live MAVLink link: a
    :class:`MavlinkDriver` on the pymavlink path (no compiled parser) whose messages go to a
    :class:`MultiSorter`.  :meth:`read_blocks` returns one block per instance."""

    def __init__(self, url: str, sources: list[ImuSource], **kwargs: Any) -> None:
        kwargs["compiled"] = False
        self.sources = list(sources)
        self.driver = MavlinkDriver(url, self.sources[0], **kwargs)
        self.multi = MultiSorter(self.sources, self.driver.counters)
        self.driver._sorter = self.multi  # type: ignore[assignment]  # the same add(msg) contract

    @property
    def axes(self) -> tuple[int, ...]:
        return self.sources[0].axes

    @property
    def counters(self) -> MavlinkCounters:
        return self.driver.counters

    def open(self) -> None:
        """Open the link; a UDP socket gets a receive buffer of :data:`MULTI_RCVBUF` bytes
        (several instances multiply the message rate, and bursts arrive while the pipelines
        identify their models)."""
        self.driver.open()
        port = getattr(self.driver.connection, "port", None)
        if isinstance(self.driver.connection, mav.mavutil.mavudp) and port is not None:
            import socket  # noqa: PLC0415

            port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, MULTI_RCVBUF)

    def close(self) -> None:
        self.driver.close()

    def local_address(self) -> tuple[str, int]:
        return self.driver.local_address()

    def read_blocks(self, timeout_s: float) -> list[SampleBlock]:
        """Wait up to ``timeout_s`` (heartbeats as :meth:`MavlinkDriver.read_block`), then one
        block per instance of everything that arrived."""
        self.driver.read_block(timeout_s)
        return self.multi.take_blocks()


class MavlinkDriver:
    """Gyro samples from a live MAVLink link.

    ``url`` is a pymavlink connection string (``udpin:127.0.0.1:14550``, ``tcp:host:port``,
    ``/dev/ttyACM0`` with ``baud``).  ``system_id`` / ``component_id`` are *our* ids, used for
    the 1 Hz HEARTBEAT (``heartbeat_hz=0`` turns it off) and for commands.

    ``signing_key`` (32 bytes, :func:`gyrod.mavlink.signing.load_key`): verify every incoming frame
    (see the module docstring) and sign what we send on ``link_id``; ``allow_unsigned``
    lets unsigned frames through (still counted).
    """

    def __init__(
        self,
        url: str,
        source: ImuSource | None = None,
        *,
        baud: int = 115200,
        system_id: int = 1,
        component_id: int = 191,
        heartbeat_hz: float = 1.0,
        clock: Any = time.monotonic,
        signing_key: bytes | None = None,
        link_id: int = 0,
        allow_unsigned: bool = False,
        compiled: bool = True,
    ) -> None:
        self.url = normalize_listen_url(url)
        self.source = source or ImuSource()
        self.baud = baud
        self.system_id = system_id
        self.component_id = component_id
        self.heartbeat_period_s = 1.0 / heartbeat_hz if heartbeat_hz > 0 else math.inf
        self.counters = MavlinkCounters()
        self._clock = clock
        self._conn: Any = None
        #: ask the sender for the IMU message at this rate (``--request-hz``; 0 = don't): after
        #: every open, and to every new UDP peer, with the next heartbeat
        self.request_rate_hz = 0.0
        self._request_due = False
        self._tap: Callable[[bytes], None] | None = None
        self._sorter = MessageSorter(self.source, self.counters)
        #: the compiled RAW_IMU parser (gyrod.hotpath.mavlink_host.RawImuParser: the same
        #: samples and counts as the guard + pymavlink + MessageSorter chain, without a Python
        #: object per message) where it applies: RAW_IMU on all three axes, no tap
        self._hot: Any = None
        if compiled and self.source.message is ImuMessage.RAW_IMU and self.source.axes == ALL_AXES:
            from gyrod.hotpath.mavlink_host import RawImuParser  # noqa: PLC0415
            from gyrod.mavlink.signing import now_timestamp  # noqa: PLC0415

            self._hot = RawImuParser(self.source, signing_key=signing_key, allow_unsigned=allow_unsigned,
                                     guard_timestamp=now_timestamp() if signing_key else 0)
        self._hot_fed = False
        self._next_heartbeat = 0.0
        self.signing_key = signing_key
        self._guard = SignatureGuard(signing_key, allow_unsigned=allow_unsigned) if signing_key else None
        # our own encoder for what we send, so that signing outgoing frames never turns on
        # pymavlink's incoming check (which the guard replaces)
        self._tx = mav.common.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        if signing_key:
            setup_outgoing(self._tx, signing_key, link_id)
        self._warned_wildcard = False

    @property
    def axes(self) -> tuple[int, ...]:
        """The gyro axes delivered (``source.axes``)."""
        return self.source.axes

    @property
    def tap(self) -> Callable[[bytes], None] | None:
        """Called with the bytes of every good message received (the daemon's tlog recorder).
        Set it before the first read: the messages then go through pymavlink, which hands
        each one's bytes over (the compiled parser does not)."""
        return self._tap

    @tap.setter
    def tap(self, fn: Callable[[bytes], None] | None) -> None:
        if fn is not None and self._hot is not None:
            if self._hot_fed:
                raise ConfigError("MavlinkDriver.tap must be set before the first read")
            self._hot = None
        self._tap = fn

    @property
    def compiled(self) -> bool:
        """True when the compiled RAW_IMU parser reads the link (RAW_IMU, all three axes, no tap)."""
        return self._hot is not None

    # -- lifecycle ---------------------------------------------------------------------
    def open(self) -> None:
        """Open the link (``DeviceError`` / ``ConfigError`` when it cannot be opened)."""
        if not self._warned_wildcard and listens_on_all_interfaces(self.url):
            self._warned_wildcard = True
            log.warning("%s listens on all network interfaces: anyone who can reach this host can "
                        "send it IMU data%s", self.url,
                        "" if self._guard else " (consider --signing-key)")
        self._conn = mav.open_connection(
            self.url,
            source_system=self.system_id,
            source_component=self.component_id,
            baud=self.baud,
            retries=0,  # one connect attempt: the daemon's reconnect loop owns the backoff (pymavlink's
            # mavtcp otherwise sleeps reconnect_delay = 1 s between its own retries, printing on stdout)
        )
        self._conn.robust_parsing = True
        self._conn.mav.robust_parsing = True
        if self._hot is not None:
            self._hot.reset_framing()  # a new link: nothing of a frame carries over (as a new pymavlink parser)
        self._next_heartbeat = self._clock()
        self._request_due = True

    def close(self) -> None:
        if self._conn is not None:
            conn, self._conn = self._conn, None
            try:
                conn.close()
            except OSError:
                pass

    def __enter__(self) -> MavlinkDriver:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connection(self) -> Any:
        """The pymavlink connection (for tests and for sending on the same link)."""
        if self._conn is None:
            raise RuntimeError("MavlinkDriver is not open")
        return self._conn

    def local_address(self) -> tuple[str, int]:
        """The bound socket address of a UDP/TCP link (for tests on ephemeral ports)."""
        addr = self.connection.port.getsockname()
        return str(addr[0]), int(addr[1])

    # -- sending -----------------------------------------------------------------------
    def _send(self, msg: Any) -> None:
        """Pack ``msg`` with our encoder (signed when a key is set) and write it to the link."""
        buf = msg.pack(self._tx)
        self._tx.seq = (self._tx.seq + 1) % 256
        try:
            self.connection.write(buf)
        except OSError as e:
            if isinstance(self._conn, mav.mavutil.mavudp):  # peer not there (ICMP): not a loss
                return
            self.counters.link_lost += 1
            raise DeviceLost(f"{self.url}: link lost while sending: {e}") from None

    def send_heartbeat(self) -> None:
        self._send(self._tx.heartbeat_encode(
            int(mav.MavType.ONBOARD_CONTROLLER),
            int(mav.MavAutopilot.INVALID),
            0,
            0,
            int(mav.MavState.ACTIVE),
        ))
        self.counters.heartbeats_sent += 1

    def request_hz(self, hz: float) -> None:
        """Ask the sender for the selected message at ``hz`` (MAV_CMD_SET_MESSAGE_INTERVAL;
        ``hz <= 0`` asks it to stop).  The command goes to the selected system/component
        (0 = broadcast where none is selected)."""
        interval_us = round(1e6 / hz) if hz > 0 else -1
        self._send(self._tx.command_long_encode(
            self.source.system_id or 0,
            self.source.component_id or 0,
            int(mav.MavCmd.SET_MESSAGE_INTERVAL),
            0,
            float(self.source.msg_id),
            float(interval_us),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ))

    def _maybe_heartbeat(self, now: float) -> None:
        if now >= self._next_heartbeat:
            self.send_heartbeat()
            self._next_heartbeat = now + self.heartbeat_period_s
            if self.request_rate_hz > 0 and self._request_due:
                self._request_due = False
                self.request_hz(self.request_rate_hz)

    # -- receiving ---------------------------------------------------------------------
    def _drain(self) -> list[bytes]:
        """Every byte that has arrived, without blocking."""
        conn = self._conn
        port = conn.port
        chunks: list[bytes] = []
        if isinstance(conn, mav.mavutil.mavudp):
            while True:
                try:
                    data, addr = port.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except ConnectionRefusedError:  # ICMP after one of our sends: not a loss
                    continue
                if conn.udp_server:
                    self._peer_seen(addr)
                chunks.append(data)
        elif isinstance(conn, mav.mavutil.mavtcp | mav.mavutil.mavtcpin):
            while True:
                try:
                    data = port.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError as e:
                    self.counters.link_lost += 1
                    raise DeviceLost(f"{self.url}: TCP link lost: {e}") from None
                if not data:
                    self.counters.link_lost += 1
                    raise DeviceLost(f"{self.url}: TCP link closed by the peer")
                chunks.append(data)
        elif isinstance(conn, mav.mavutil.mavserial):
            try:
                n = port.in_waiting
                data = port.read(n) if n else b""
            except OSError as e:  # serial.SerialException is an OSError
                self.counters.link_lost += 1
                raise DeviceLost(f"{self.url}: serial link lost: {e}") from None
            if data:
                chunks.append(data)
        else:
            raise ConfigError(f"{self.url}: unsupported MAVLink transport for the input driver")
        return chunks

    def _peer_seen(self, addr: tuple[str, int]) -> None:
        """A datagram from ``addr`` on a listening UDP link: our heartbeats and commands go
        to it from now on; a new peer is greeted at once and asked for the IMU message."""
        conn = self._conn
        if addr not in conn.clients:
            self._next_heartbeat = 0.0  # greet a new peer at once
            self._request_due = True  # and ask it for the IMU message
        conn.clients.add(addr)
        conn.clients_last_alive[addr] = time.time()

    def compiled_link(self) -> CompiledLink | None:
        """What a compiled caller that reads the link itself needs
        (:class:`gyrod.compiled_path.rows_host.RawImuInput`), or None where it cannot: the compiled
        RAW_IMU parser in use (RAW_IMU on three axes, no tap) on an open listening UDP link
        (``udpin:``) over IPv4.  TCP, serial, ``udpout:`` as input and a tap keep
        :meth:`read_block`.  From then on the tap can no longer be set."""
        conn = self._conn
        if self._hot is None or not isinstance(conn, mav.mavutil.mavudp) or not conn.udp_server:
            return None
        import socket  # noqa: PLC0415

        if conn.port.family != socket.AF_INET:
            return None
        self._hot_fed = True
        return CompiledLink(self._hot, conn.port.fileno(), self._peer_seen, lambda: self._feed_compiled([], True),
                            self._maybe_heartbeat)

    def feed(self, data: bytes, *, datagram: bool = False) -> None:
        """Parse raw MAVLink bytes (also used by tests to inject corrupt frames); with a
        signing key only the frames the guard accepts reach pymavlink.  ``datagram``: the
        bytes are one whole UDP datagram (no frame continues in the next)."""
        if self._hot is not None:
            self._feed_compiled([data], datagram)
            return
        self.counters.bytes_received += len(data)
        guard = self._guard
        if guard is not None:
            data = guard.filter(data, datagram=datagram)
            g, c = guard.counters, self.counters
            c.unsigned, c.bad_signature, c.replayed = g.unsigned, g.bad_signature, g.replayed
            if not data:
                return
        try:
            msgs = self._conn.mav.parse_buffer(data)
        except mav.common.MAVError:  # robust parsing returns BAD_DATA instead; belt and braces
            self.counters.bad_data += 1
            return
        tap = self.tap
        for m in msgs or ():
            self._sorter.add(m)
            if tap is not None and m.get_type() != "BAD_DATA":
                tap(m.get_msgbuf())

    def read_block(self, timeout_s: float) -> SampleBlock:
        """Wait up to ``timeout_s`` for data, then take *everything* that has arrived
        (non-blocking) and return it as one block, possibly empty (no IMU message arrived,
        or the timeout passed).  Sends the HEARTBEAT when due, also while waiting.
        Raises :class:`DeviceLost` when a TCP or serial link goes away."""
        conn = self.connection
        now = self._clock()
        deadline = now + max(timeout_s, 0.0)
        fd = conn.port.fileno()
        while True:
            self._maybe_heartbeat(now)
            wait = max(0.0, min(deadline, self._next_heartbeat) - now)
            try:
                ready, _, _ = select.select([fd], [], [], wait)
            except (OSError, ValueError) as e:
                raise DeviceLost(f"{self.url}: link lost: {e}") from None
            if ready:
                break
            now = self._clock()
            if now >= deadline:
                return SampleBlock.empty()
        datagram = isinstance(conn, mav.mavutil.mavudp)
        chunks = self._drain()
        if self._hot is not None:
            self._feed_compiled(chunks, datagram)  # every chunk in one call
        else:
            for data in chunks:
                self.feed(data, datagram=datagram)
        return self.take_block()

    def _feed_compiled(self, chunks: list[bytes], datagram: bool) -> None:
        """:meth:`feed` for every chunk, in one call of the compiled parser; its counters
        copied into :attr:`counters` (the same names)."""
        hot = self._hot
        self._hot_fed = True
        if chunks:
            hot.feed_chunks(chunks, datagram=datagram)
        got = hot.counters()
        c = self.counters
        for name in _PARSER_COUNTED:
            setattr(c, name, got[name])

    def take_block(self) -> SampleBlock:
        """The samples :meth:`feed` parsed since the last :meth:`read_block` or call."""
        if self._hot is not None:
            return self._hot.take_block()
        if isinstance(self._sorter, MultiSorter):  # MultiMavlinkDriver takes its blocks itself
            return SampleBlock.empty()
        return self._sorter.take_block()


def _split_host(url: str) -> tuple[str, str, str] | None:
    """``(scheme, host, port)`` of a ``udpin:`` / ``tcpin:`` URL, else None."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in ("udpin", "tcpin"):
        return None
    host, _, port = rest.rpartition(":")
    return scheme, host.strip("[]"), port


def normalize_listen_url(url: str) -> str:
    """A listening URL without a host (``udpin:14550``, ``udpin::14550``) listens on
    127.0.0.1; every other URL is returned unchanged."""
    parts = _split_host(url)
    if parts is None or parts[1]:
        return url
    return f"{parts[0]}:127.0.0.1:{parts[2]}"


def listens_on_all_interfaces(url: str) -> bool:
    """True for a ``udpin:`` / ``tcpin:`` URL bound to a wildcard address."""
    parts = _split_host(url)
    return parts is not None and parts[1] in ("0.0.0.0", "::", "*")


__all__ = [
    "listens_on_all_interfaces",
    "normalize_listen_url",
    "DeviceLost",
    "ImuMessage",
    "ImuSource",
    "CompiledLink",
    "MavlinkCounters",
    "MavlinkDriver",
    "MessageSorter",
    "MultiMavlinkDriver",
    "MultiSorter",
    "RawImuUnits",
    "imu_message_to_sample",
    "mark_out_of_order",
    "message_time_us",
    "source_matches",
]
