"""Seeded fuzz streams for the compiled hot path (``gyrod.hotpath``): the tests and the
benchmark (:mod:`gyrod.lab.hotpath_bench`) feed the same bytes to a kernel and to its Python
reference and compare the results.

* :func:`serial_stream`: ADXRS300 sampler bytes (binary or ascii) mixing good records with
  every defect of ``docs/serial-protocol.md``: random junk rich in sync / marker bytes, torn
  records, bit flips, splices, repeated, reordered and skipped sequence numbers, time and
  sequence wraps, rails and out-of-range counts; ascii also near-records the grammar must
  refuse (too many digits, numbers out of range, lowercase hex, a missing CR, overlong lines).
* :func:`mavlink_stream`: MAVLink frames (RAW_IMU v1 and v2, other known and unknown messages,
  signed with the right key, a wrong key or a stale timestamp, bad CRCs, bad incompat flags,
  torn and spliced frames, junk), built with pymavlink's encoder.
* :func:`split_points`: a random split of a stream into pieces (1 byte to several kB).

Pure functions of a ``numpy.random.Generator``: the same seed gives the same bytes.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.drivers.adxrs300 import WireFormat, encode_binary, nmea_checksum

_ASCII_SPICE = b"$$$\r\n\n*,,GYR0123456789AFaf"
_BIN_SPICE = bytes([0xA5, 0x5A, 0xA5, 0x5A, 0x01, 0x0E, 0xA5])


def _junk(rng: np.random.Generator, fmt: WireFormat, max_len: int) -> bytes:
    n = int(rng.integers(0, max_len + 1))
    raw = rng.integers(0, 256, n, dtype=np.uint8)
    spice = np.frombuffer(_ASCII_SPICE if fmt is WireFormat.ASCII else _BIN_SPICE, np.uint8)
    pick = rng.random(n) < 0.3
    raw[pick] = spice[rng.integers(0, spice.shape[0], int(pick.sum()))]
    return raw.tobytes()


def _ascii_record(rng: np.random.Generator, seq: int, t_us: int, counts: list[int], temp: int) -> bytes:
    """A record, usually valid, sometimes one the grammar or the range check must refuse."""
    fields = [str(seq), str(t_us), *(str(c) for c in counts), str(temp)]
    r = rng.random()
    hexfmt = b"%02X"
    end = b"\r\n"
    if r < 0.03:
        k = int(rng.integers(0, 6))
        fields[k] = "0" * int(rng.integers(1, 4)) + fields[k]  # leading zeros (may get too long)
    elif r < 0.05:
        k = int(rng.integers(0, 6))
        fields[k] = str(int(rng.integers(0, 10**11)))  # out of range or too many digits
    elif r < 0.07:
        hexfmt = b"%02x"
    elif r < 0.08:
        end = b"\n"
    elif r < 0.09:
        fields[int(rng.integers(0, 6))] = ""
    body = ("GYR," + ",".join(fields)).encode("ascii")
    chk = nmea_checksum(body)
    if rng.random() < 0.03:
        chk ^= int(rng.integers(1, 256))
    return b"$" + body + b"*" + hexfmt % chk + end


def serial_stream(rng: np.random.Generator, fmt: WireFormat, n_records: int) -> bytes:
    """``n_records`` sampler records with defects and junk between them (see the module)."""
    parts: list[bytes] = []
    seq = int(rng.integers(0, 1 << 16))
    t_us = int(rng.integers(0, 1 << 32))
    prev = b""
    for _ in range(n_records):
        r = rng.random()
        if r < 0.93:
            seq += 1
        elif r < 0.97:
            seq += int(rng.integers(2, 40))
        elif r < 0.997:
            seq -= int(rng.integers(0, 4))
        elif r < 0.99995:
            seq += int(rng.integers(40, 32000))
        else:
            seq += int(rng.integers(32000, 65536))  # read as a step back: duplicates follow
        r = rng.random()
        if r < 0.97:
            t_us += 1000
        elif r < 0.995:
            t_us -= int(rng.integers(0, 5000))
        else:
            t_us += int(rng.integers(0, 2_000_000_000))  # forward; wraps the 32-bit clock often
        r = rng.random()
        if r < 0.85:
            counts = [int(v) for v in np.clip(2048 + rng.normal(0, 40, 3), 0, 4095)]
        elif r < 0.93:
            counts = [int(rng.choice([0, 4095, 800, 3300, 2048])) for _ in range(3)]
        else:
            counts = [int(v) for v in rng.integers(0, 1 << 16, 3)]
        temp = int(rng.integers(0, 1 << 16)) if rng.random() < 0.05 else int(rng.integers(2000, 2300))
        s, t = seq % (1 << 16), t_us % (1 << 32)
        rec = encode_binary(s, t, counts, temp) if fmt is WireFormat.BINARY else _ascii_record(rng, s, t, counts, temp)
        r = rng.random()
        if r < 0.04:  # bit flip
            b = bytearray(rec)
            b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
            rec = bytes(b)
        elif r < 0.07:  # torn: cut short, the next record follows at once
            rec = rec[: int(rng.integers(1, len(rec)))]
        elif r < 0.09:  # splice: junk inside the record
            k = int(rng.integers(1, len(rec)))
            rec = rec[:k] + _junk(rng, fmt, 6) + rec[k:]
        elif r < 0.11 and prev:  # the previous record again
            rec = prev + rec
        elif r < 0.12 and fmt is WireFormat.ASCII:  # a start marker with no end for > 82 bytes
            rec = b"$GYR," + b"1" * int(rng.integers(70, 100)) + rec
        parts.append(rec)
        prev = rec
        if rng.random() < 0.15:
            parts.append(_junk(rng, fmt, 30))
    return b"".join(parts)


def split_points(rng: np.random.Generator, n_bytes: int) -> list[int]:
    """Cut positions (sorted, last = ``n_bytes``) of a random split: piece lengths mostly of
    1-40 bytes, a quarter of 1-3 bytes and one in 200 of up to 6 kB (many records in one read)."""
    cuts: list[int] = []
    pos = 0
    while pos < n_bytes:
        r = rng.random()
        if r < 0.25:
            step = int(rng.integers(1, 4))
        elif r < 0.995:
            step = int(rng.integers(1, 41))
        else:
            step = int(rng.integers(41, 6000))
        pos = min(n_bytes, pos + step)
        cuts.append(pos)
    return cuts


def pieces(data: bytes, cuts: list[int]) -> list[bytes]:
    """``data`` cut at ``cuts`` (from :func:`split_points`)."""
    out: list[bytes] = []
    start = 0
    for c in cuts:
        out.append(data[start:c])
        start = c
    return out


# ------------------------------------------------------------------------------- MAVLink


def _raw_imu(mav: Any, rng: np.random.Generator, t_us: int, v1: bool) -> bytes:
    g = [int(v) for v in rng.integers(-32768, 32768, 3)]
    temp = int(rng.choice([0, int(rng.integers(-32768, 32768))]))
    imu_id = int(rng.choice([0, 0, 0, 1]))
    msg = mav.raw_imu_encode(t_us, 1, -2, 1000, g[0], g[1], g[2], 3, 4, 5, imu_id, temp)
    return bytes(msg.pack(mav, force_mavlink1=v1))


def mavlink_stream(rng: np.random.Generator, n_frames: int, key: bytes | None = None,
                   wrong_key: bytes | None = None, sign_ts0: int = 400_000_000_000) -> list[bytes]:
    """``n_frames`` MAVLink items (frames, damaged frames, junk) as a list, one per would-be
    datagram.  With ``key`` most frames are signed with it (three senders, links 0 and 1,
    timestamps from ``sign_ts0`` (10 us units) increasing, sometimes replayed), some with
    ``wrong_key``, some by a sender whose timestamps are 120 s behind ``sign_ts0`` (a stale
    new stream), some unsigned."""
    from gyrod.mavlink import dialect as mavd  # noqa: PLC0415 - pymavlink only where used

    senders = [mavd.mavutil.mavlink.MAVLink(None, srcSystem=s, srcComponent=c) for s, c in ((1, 1), (1, 2), (7, 1))]
    bad = mavd.mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    stale = mavd.mavutil.mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    if key is not None:
        for k, m in enumerate(senders):
            m.signing.secret_key = key
            m.signing.sign_outgoing = True
            m.signing.link_id = k % 2
            m.signing.timestamp = sign_ts0 + k * 1000
        bad.signing.secret_key = wrong_key or bytes(32)
        bad.signing.sign_outgoing = True
        bad.signing.timestamp = sign_ts0 + 50_000_000  # far ahead: must not lock the stream out
        stale.signing.secret_key = key
        stale.signing.sign_outgoing = True
        stale.signing.link_id = 2
        stale.signing.timestamp = sign_ts0 - 12_000_000
    t_us = int(rng.integers(0, 1 << 40))
    items: list[bytes] = []
    last: bytes = b""
    for _ in range(n_frames):
        mav = senders[int(rng.choice(3, p=[0.8, 0.1, 0.1]))]
        r = rng.random()
        t_us += 10_000 if rng.random() < 0.95 else int(rng.integers(-50_000, 50_000))
        t_us = max(t_us, 0)
        if key is not None and rng.random() < 0.03:
            mav = bad
        elif key is not None and rng.random() < 0.01:
            mav = stale
        old_sign = mav.signing.sign_outgoing
        if key is not None and rng.random() < 0.05:
            mav.signing.sign_outgoing = False  # an unsigned frame on a signed link
        if r < 0.55:
            frame = _raw_imu(mav, rng, t_us, v1=key is None and rng.random() < 0.2)
        elif r < 0.75:
            frame = bytes(mav.attitude_encode(t_us // 1000 & 0xFFFFFFFF, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
        elif r < 0.82:
            frame = bytes(mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav))
        elif r < 0.88:
            frame = bytes(mav.named_value_float_encode(1, b"abc", 1.5).pack(mav))
        elif r < 0.92:  # an unknown message id (a frame no dialect here knows)
            frame = _unknown_frame(rng, mav)
        else:
            frame = _raw_imu(mav, rng, t_us, v1=False)
        mav.seq = (mav.seq + 1) % 256
        mav.signing.sign_outgoing = old_sign
        r = rng.random()
        if r < 0.04:
            b = bytearray(frame)
            b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
            frame = bytes(b)
        elif r < 0.06:
            frame = frame[: int(rng.integers(1, len(frame)))]
        elif r < 0.07:
            b = bytearray(frame)
            if b[0] == 0xFD:
                b[2] |= 0x02  # an incompat flag nobody knows
            frame = bytes(b)
        elif r < 0.09 and last:
            frame = last  # replayed (the same bytes again)
        elif r < 0.11:
            k = int(rng.integers(1, len(frame)))
            frame = frame[:k] + _mav_junk(rng, 8) + frame[k:]
        last = frame
        if rng.random() < 0.08:
            frame = _mav_junk(rng, 20) + frame
        items.append(frame)
    return items


def _mav_junk(rng: np.random.Generator, max_len: int) -> bytes:
    n = int(rng.integers(1, max_len + 1))
    raw = rng.integers(0, 256, n, dtype=np.uint8)
    pick = rng.random(n) < 0.2
    raw[pick] = rng.choice(np.array([0xFD, 0xFE, 0x00, 0x1B], np.uint8), int(pick.sum()))
    return raw.tobytes()


def _unknown_frame(rng: np.random.Generator, mav: Any) -> bytes:
    """A MAVLink 2 frame of message id 0xABCDE (in no dialect), CRC with extra 0."""
    from gyrod.mavlink import dialect as mavd  # noqa: PLC0415

    payload = rng.integers(0, 256, int(rng.integers(1, 20)), dtype=np.uint8).tobytes()
    msg_id = 0xABCDE
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                      msg_id & 0xFFFF, msg_id >> 16)
    crc = mavd.common.x25crc(hdr[1:] + payload + b"\x00").crc
    return hdr + payload + struct.pack("<H", crc)


def random_block(rng: np.random.Generator, n: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64],
                                                            npt.NDArray[np.float64], npt.NDArray[np.uint32]]:
    """Samples for the HIGHRES_IMU encoder: ``t_us``, ``rate_rad_s`` (n, 3; some NaN, inf,
    -0.0, subnormal and float32-rounding cases), ``temp_c`` (some NaN) and flags (some
    without TEMP_VALID)."""
    t = np.cumsum(rng.integers(1, 5000, n)).astype(np.int64) + int(rng.integers(0, 1 << 40))
    r = rng.normal(0, 2.0, (n, 3))
    special = np.array([np.nan, np.inf, -np.inf, -0.0, 0.0, 5e-324, 1e-40, 3.0e38, -3.0e38, 1 + 2**-24, 1 + 3 * 2**-25])
    pick = rng.random((n, 3)) < 0.05
    r[pick] = special[rng.integers(0, special.shape[0], int(pick.sum()))]
    temp = rng.normal(30, 10, n)
    temp[rng.random(n) < 0.1] = np.nan
    flags = np.where(rng.random(n) < 0.8, 0x80, 0).astype(np.uint32)
    return t, r, temp, flags
