"""ADXRS300 sampler-board wire protocol: constants, frame layouts, CRC and checksum, and
the reference encoder (``docs/serial-protocol.md`` is the specification).

``binary`` (default), 20 bytes, little-endian::

    0  A5 5A   sync
    2  u8      type: 0x01 (rate sample) | not-fitted channel mask << 4 (0x01 = three gyros)
    3  u8      payload length = 14
    4  u16     sequence number (wraps at 65536)
    6  u32     sampler time in us (wraps at 2**32 us, ~71.6 min)
    10 u16 x3  ADC counts of the x, y, z rate outputs
    16 u16     ADC counts of the TEMP pin
    18 u16     CRC-16/CCITT-FALSE over bytes 2..17

``ascii``: ``$GYR,<seq>,<t_us>,<x>,<y>,<z>,<temp>*HH\\r\\n``, HH the hex XOR of the
characters between ``$`` and ``*``.

A board with fewer gyros (the ADXRS300 is a single-axis part) says which channels are not
fitted: binary in the type byte's high nibble (bit 4 x, bit 5 y, bit 6 z; the counts of such a
channel are sent as 0 and never read), ascii by an empty field (``$GYR,7,1000,2048,,,2150*HH``).
At least one channel is fitted; frames of a three-gyro board are unchanged.

Pure (no I/O).  The encoders raise ValueError on counts that do not fit in 16 bits and wrap
``seq`` and ``t_us`` as the board does.
"""

from __future__ import annotations

import binascii
import enum
import struct
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

# ----------------------------------------------------------------------------- wire constants

SYNC = b"\xa5\x5a"
FRAME_TYPE_SAMPLE = 0x01  #: the frame kind, the type byte's low nibble


class WireFormat(enum.Enum):
    """The sampler board's output format."""

    BINARY = "binary"
    ASCII = "ascii"


class Channel(enum.IntFlag):
    """Gyro channels of a frame, as the not-fitted mask of the type byte's high nibble."""

    NONE = 0
    X = 1
    Y = 2
    Z = 4


#: type byte bit of the not-fitted mask's lowest channel (x): type = 0x01 | mask << 4
NOT_FITTED_SHIFT = 4
#: every valid rate-sample type byte: 0x01 (three gyros) ... 0x61 (x only); 0x71 (none) is not
SAMPLE_TYPES = frozenset(FRAME_TYPE_SAMPLE | (m << NOT_FITTED_SHIFT) for m in range(7))


def type_byte(not_fitted: Channel | int = Channel.NONE) -> int:
    """The type byte of a rate sample whose ``not_fitted`` channels are absent."""
    m = int(not_fitted)
    if not 0 <= m <= 6:
        raise ValueError(f"not-fitted mask must be 0..6 (at least one channel fitted), got {m}")
    return FRAME_TYPE_SAMPLE | (m << NOT_FITTED_SHIFT)


def not_fitted_mask(axes: Sequence[int]) -> Channel:
    """The not-fitted mask of a board whose fitted channels are ``axes`` (indices 0..2)."""
    fitted = {int(a) for a in axes}
    if not fitted or not fitted <= {0, 1, 2}:
        raise ValueError(f"fitted channels must be a non-empty subset of 0, 1, 2, got {tuple(axes)}")
    return Channel(sum(1 << a for a in range(3) if a not in fitted))


def fitted_axes(not_fitted: int) -> tuple[int, ...]:
    """The fitted channel indices of a not-fitted mask: 0b110 -> (0,)."""
    return tuple(a for a in range(3) if not (int(not_fitted) >> a) & 1)
PAYLOAD_LEN = 14
FRAME_LEN = 20  # sync 2 + type 1 + length 1 + payload 14 + crc 2
CRC_INIT = 0xFFFF
SEQ_MOD = 1 << 16
TIME_MOD = 1 << 32
#: Longest ascii record accepted, ``$`` to ``\n`` inclusive (the NMEA limit).  A ``$`` with
#: no terminator within this many bytes is an overlong line.
MAX_ASCII_LINE = 82
DEFAULT_BAUD = 921600

#: Raw binary frame layout (packed, little-endian), 20 bytes.
RAW_FRAME_DTYPE = np.dtype(
    [
        ("sync", "<u2"),
        ("type", "u1"),
        ("length", "u1"),
        ("seq", "<u2"),
        ("t_us", "<u4"),
        ("counts", "<u2", (3,)),
        ("temp", "<u2"),
        ("crc", "<u2"),
    ]
)
assert RAW_FRAME_DTYPE.itemsize == FRAME_LEN

#: What the parsers return: one row per good frame, raw (wrapped) wire values, plus the
#: offsets of the frame's first byte and of the byte after it in the parsed buffer, and the
#: frame's not-fitted channel mask (:class:`Channel` bits; 0 = three gyros; counts of a
#: channel not fitted are 0).
FRAME_DTYPE = np.dtype(
    [
        ("offset", "<i8"),
        ("end", "<i8"),
        ("seq", "<u2"),
        ("t_us", "<u4"),
        ("counts", "<u2", (3,)),
        ("temp", "<u2"),
        ("absent", "u1"),
    ]
)

_HEADER = struct.Struct("<BBHIHHHH")  # type, length, seq, t_us, x, y, z, temp (bytes 2..17)


def _crc_table() -> npt.NDArray[np.uint16]:
    table = np.zeros(256, np.uint16)
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table[i] = crc & 0xFFFF
    table.flags.writeable = False
    return table


#: the byte table of CRC-16/CCITT-FALSE (read-only), for table-driven implementations
CRC16_TABLE = _crc_table()
_CRC_TABLE = CRC16_TABLE


def crc16_ccitt_false(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xorout)."""
    return binascii.crc_hqx(data, CRC_INIT)


def crc16_rows(rows: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint16]:
    """CRC-16/CCITT-FALSE of every row of a 2-D uint8 array, vectorised over rows
    (table-driven, one numpy step per column).  Same result as :func:`crc16_ccitt_false`."""
    crc = np.full(rows.shape[0], CRC_INIT, np.uint16)
    for col in range(rows.shape[1]):
        idx = ((crc >> 8) ^ rows[:, col]).astype(np.uint8)
        crc = ((crc << 8) ^ _CRC_TABLE[idx]).astype(np.uint16, copy=False)
    return crc


def nmea_checksum(body: bytes) -> int:
    """XOR of the bytes of ``body`` (the characters between ``$`` and ``*``)."""
    x = 0
    for b in body:
        x ^= b
    return x


# ----------------------------------------------------------------------------- encoder


def _check_u16(name: str, v: int) -> int:
    v = int(v)
    if not 0 <= v <= 0xFFFF:
        raise ValueError(f"{name} must fit in 16 bits, got {v}")
    return v


def _counts_and_mask(counts_xyz: Sequence[int | None]) -> tuple[list[int], int]:
    """Counts of x, y, z (0 for a channel not fitted) and the not-fitted mask; ``None`` in
    ``counts_xyz`` marks a channel that is not fitted (at least one must be)."""
    if len(counts_xyz) != 3:
        raise ValueError(f"want counts for x, y, z (None where not fitted), got {len(counts_xyz)}")
    mask = sum(1 << a for a, c in enumerate(counts_xyz) if c is None)
    if mask == 7:
        raise ValueError("at least one gyro channel must be fitted")
    return [0 if c is None else _check_u16("counts", c) for c in counts_xyz], mask


def encode_binary(seq: int, t_us: int, counts_xyz: Sequence[int | None], temp_count: int) -> bytes:
    """One 20-byte binary frame.  ``seq`` and ``t_us`` are wrapped (mod 2**16, 2**32)
    here; counts must be 0..65535 (ValueError otherwise), ``None`` for a channel that is not
    fitted (sent as 0, its bit set in the type byte).  CRC by ``binascii.crc_hqx``."""
    (x, y, z), mask = _counts_and_mask(counts_xyz)
    body = _HEADER.pack(
        type_byte(mask),
        PAYLOAD_LEN,
        int(seq) % SEQ_MOD,
        int(t_us) % TIME_MOD,
        x,
        y,
        z,
        _check_u16("temp_count", temp_count),
    )
    return SYNC + body + struct.pack("<H", crc16_ccitt_false(body))


def encode_ascii(seq: int, t_us: int, counts_xyz: Sequence[int | None], temp_count: int) -> bytes:
    """One ascii record ``$GYR,seq,t_us,x,y,z,temp*HH\\r\\n`` (seq, t_us wrapped as binary);
    a channel whose count is ``None`` is not fitted: its field is empty."""
    counts, mask = _counts_and_mask(counts_xyz)
    x, y, z = ("" if (mask >> a) & 1 else str(c) for a, c in enumerate(counts))
    t = _check_u16("temp_count", temp_count)
    body = f"GYR,{int(seq) % SEQ_MOD},{int(t_us) % TIME_MOD},{x},{y},{z},{t}".encode("ascii")
    return b"$" + body + b"*%02X\r\n" % nmea_checksum(body)


def encode_binary_many(
    seq: npt.ArrayLike, t_us: npt.ArrayLike, counts_xyz: npt.ArrayLike, temp_count: npt.ArrayLike,
    axes: Sequence[int] = (0, 1, 2),
) -> bytes:
    """Many binary frames at once (vectorised; byte-identical to repeated
    :func:`encode_binary`).  ``counts_xyz`` has shape (n, 3); ``axes`` the fitted channels
    (the counts of the others are sent as 0, whatever the array holds)."""
    mask = int(not_fitted_mask(axes))
    s = np.asarray(seq, np.int64)
    n = s.shape[0]
    c = np.asarray(counts_xyz, np.int64).reshape(n, 3)
    if mask:
        c = np.where([not (mask >> a) & 1 for a in range(3)], c, 0)
    tc = np.asarray(temp_count, np.int64).reshape(n)
    if (c < 0).any() or (c > 0xFFFF).any() or (tc < 0).any() or (tc > 0xFFFF).any():
        raise ValueError("counts must fit in 16 bits")
    raw = np.zeros(n, RAW_FRAME_DTYPE)
    raw["sync"] = 0x5AA5
    raw["type"] = type_byte(mask)
    raw["length"] = PAYLOAD_LEN
    raw["seq"] = s % SEQ_MOD
    raw["t_us"] = np.asarray(t_us, np.int64) % TIME_MOD
    raw["counts"] = c
    raw["temp"] = tc
    rows = raw.view(np.uint8).reshape(n, FRAME_LEN)
    raw["crc"] = crc16_rows(rows[:, 2:18])
    return raw.tobytes()
