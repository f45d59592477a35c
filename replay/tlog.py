"""MAVLink telemetry logs (``.tlog``): the selected IMU message as SampleBlocks.

A tlog is a sequence of (8-byte big-endian UNIX time in us, MAVLink frame) records, as
QGroundControl and MAVProxy write them; pymavlink's ``mavlogfile`` reads it.  The samples'
time is the *sensor* time in the message (RAW_IMU ``time_usec``, SCALED_IMU ``time_boot_ms``),
never the log's wall-clock stamps.  Decoding and units are those of
:mod:`gyrod.drivers.mavlink_in` (RAW_IMU in mrad/s by default, as ArduPilot sends it).

Corrupt frames (CRC errors, unknown ids) are counted in ``counters.bad_data``; they never stop
the reader.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from gyrod.drivers.mavlink_in import ImuSource, MavlinkCounters, MessageSorter
from gyrod.errors import InputError
from gyrod.mavlink import dialect as mav
from gyrod.samples import SampleBlock


class TlogReader:
    """Iterate a tlog as blocks of at most ``block_size`` samples of ``source``.

    ``counters`` fills in as the file is read (complete once iteration ends).
    """

    def __init__(self, path: str | Path, source: ImuSource | None = None,
                 block_size: int = 256) -> None:
        self.path = Path(path)
        self.source = source or ImuSource()
        self.block_size = max(1, int(block_size))
        self.counters = MavlinkCounters()
        if not self.path.is_file():
            raise InputError(str(path), "no such file")

    def __iter__(self) -> Iterator[SampleBlock]:
        try:
            conn = mav.mavutil.mavlink_connection(str(self.path), robust_parsing=True)
        except OSError as e:
            raise InputError(str(self.path), f"cannot read: {e}") from None
        sorter = MessageSorter(self.source, self.counters)
        try:
            while True:
                msg = conn.recv_msg()
                if msg is None:
                    break
                sorter.add(msg)
                if len(sorter.t) >= self.block_size:
                    yield sorter.take_block()
            last = sorter.take_block()
            if len(last):
                yield last
        finally:
            conn.close()


def read_tlog(path: str | Path, source: ImuSource | None = None,
              block_size: int = 256) -> Iterator[SampleBlock]:
    """Blocks of the selected IMU message from a tlog (see :class:`TlogReader`)."""
    return iter(TlogReader(path, source, block_size))
