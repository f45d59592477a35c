"""Write the golden serial streams and their expected decodes (run once; commit the output).

    python tests/golden/serial/make_golden.py

For each defect and each wire format: ``<format>_<case>.bin`` (the bytes, made with the
reference encoder) and ``<format>_<case>.json`` (what gyrod must decode from them).  The
expected values are written out here from what each case was built to contain, and the
rates and temperatures from the documented ADC equations (docs/serial-protocol.md) -- not
by running the decoder -- so a change in the decoder's numbers or counts shows as a failing
test, and a deliberate change means editing this script and regenerating.

Boards with fewer gyros (``one_gyro``, ``two_gyro``, ``fitted_mismatch``): a channel that is not
fitted is ``null`` in ``rate_rad_s`` and its count 0 on the wire; ``absent`` lists each frame's
not-fitted mask (bit 0 x, 1 y, 2 z), ``axes`` the board's fitted channels.  The three-gyro cases
are written exactly as before this key existed (no ``absent``, no ``axes``, no
``axes_mismatch`` counter), so their files do not change.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from gyrod.drivers.adxrs300 import encode_ascii, encode_binary

HERE = Path(__file__).resolve().parent

# Datasheet model, written out (docs/serial-protocol.md, "ADC model").
BITS, VREF_V, NULL_V, SENS_V_PER_DPS, RANGE_DPS = 12, 5.0, 2.5, 0.005, 300.0
TEMP_V_25C, TEMP_V_PER_K = 2.50, 0.0084
TEMP_VALID, GAP_BEFORE, NOT_FINITE = 1 << 7, 1 << 4, 1 << 3


def rate_rad_s(count: int) -> float:
    return (count * VREF_V / 2**BITS - NULL_V) / SENS_V_PER_DPS * math.pi / 180.0


def temp_c(count: int) -> float:
    return 25.0 + (count * VREF_V / 2**BITS - TEMP_V_25C) / TEMP_V_PER_K


@dataclass
class Frame:
    seq: int  # unwrapped
    t_us: int  # unwrapped
    counts: tuple[int | None, int | None, int | None]  # None: channel not fitted
    temp: int

    @property
    def absent(self) -> int:
        return sum(1 << a for a, c in enumerate(self.counts) if c is None)

    def encode(self, fmt: str) -> bytes:
        enc = encode_binary if fmt == "binary" else encode_ascii
        return enc(self.seq, self.t_us, self.counts, self.temp)


@dataclass
class Case:
    name: str
    description: str
    data: bytes
    good: list[Frame]  # frames gyrod must decode, in order
    counters: dict[str, int]
    gap_before: set[int] = field(default_factory=set)  # indexes into good
    board: tuple[int, ...] = (0, 1, 2)  # the board's fitted channels (the first frame's)


def frames(seqs: list[int], times: list[int]) -> list[Frame]:
    out = []
    for k, (s, t) in enumerate(zip(seqs, times, strict=True)):
        # Rates well inside +-300 deg/s: no saturation in these cases.
        out.append(Frame(s, t, (2048 + 37 * k, 2048 - 23 * k, 1900 + 11 * k), 2048 + 9 * k))
    return out


def zero_counters(**kw: int) -> dict[str, int]:
    names = (
        "frames crc_errors checksum_errors bad_header malformed overlong_lines junk_bytes "
        "resyncs seq_gaps samples_missing duplicates out_of_order saturated truncated_at_eof"
    ).split()
    c = dict.fromkeys(names, 0)
    c.update(kw)
    return c


def cases(fmt: str) -> list[Case]:
    enc = {True: "crc_errors", False: "checksum_errors"}[fmt == "binary"]
    base = frames(list(range(100, 108)), [1_000_000 + 1000 * k for k in range(8)])
    blobs = [f.encode(fmt) for f in base]
    for b in blobs:  # the cases below rely on no sync/start marker inside a frame
        assert (b[2:].find(b"\xa5\x5a") < 0) if fmt == "binary" else (b.count(b"$") == 1)
    out: list[Case] = []

    out.append(Case("good", "eight consecutive frames", b"".join(blobs), base, zero_counters(frames=8)))

    bad = bytearray(blobs[3])
    if fmt == "binary":
        bad[10] ^= 0x01  # one bit of the x counts: the CRC no longer matches
    else:
        star = bad.index(b"*")
        bad[star + 1 : star + 3] = b"%02X" % (int(bad[star + 1 : star + 3], 16) ^ 0x55)
    out.append(
        Case(
            "bad_crc",
            "frame 4 of 8 fails its CRC/checksum: dropped, counted, and a gap before frame 5",
            b"".join(blobs[:3]) + bytes(bad) + b"".join(blobs[4:]),
            base[:3] + base[4:],
            zero_counters(
                frames=7,
                **{enc: 1},
                junk_bytes=len(bad),
                resyncs=1,
                seq_gaps=1,
                samples_missing=1,
            ),
            {3},
        )
    )

    torn = blobs[3][:11]
    # binary: sync + good header + 9 bytes of frame 5 fail the CRC; ascii: a `$` before `\n`.
    torn_kind = {"crc_errors": 1} if fmt == "binary" else {"malformed": 1}
    out.append(
        Case(
            "torn",
            "frame 4 of 8 is cut after 11 bytes and frame 5 follows at once",
            b"".join(blobs[:3]) + torn + b"".join(blobs[4:]),
            base[:3] + base[4:],
            zero_counters(frames=7, **torn_kind, junk_bytes=11, resyncs=1, seq_gaps=1, samples_missing=1),
            {3},
        )
    )

    junk = bytes((7 * k + 3) % 251 for k in range(37))  # no A5 and no `$` (0x24)
    assert b"\xa5" not in junk and b"$" not in junk
    out.append(
        Case(
            "junk_prefix",
            "37 junk bytes (a port opened mid-stream), then eight frames",
            junk + b"".join(blobs),
            base,
            zero_counters(frames=8, junk_bytes=37, resyncs=1),
        )
    )

    out.append(
        Case(
            "eof_mid_frame",
            "seven frames, then the first 13 bytes of the eighth and end of file",
            b"".join(blobs[:7]) + blobs[7][:13],
            base[:7],
            zero_counters(frames=7, junk_bytes=13, truncated_at_eof=1),
        )
    )

    gap = frames([10, 11, 12, 20, 21], [5000 * k for k in range(5)])
    out.append(
        Case(
            "seq_gap",
            "sequence 10, 11, 12, then 20, 21: seven samples missing before 20",
            b"".join(f.encode(fmt) for f in gap),
            gap,
            zero_counters(frames=5, seq_gaps=1, samples_missing=7),
            {3},
        )
    )

    wrap = frames([65533 + k for k in range(6)], [2**32 - 2500 + 1000 * k for k in range(6)])
    out.append(
        Case(
            "time_wrap",
            "sequence wraps 65535 -> 0 and the u32 time wraps 2**32 -> 0: both unwrap",
            b"".join(f.encode(fmt) for f in wrap),
            wrap,
            zero_counters(frames=6),
        )
    )

    def fitted(fs: list[Frame], axes: tuple[int, ...]) -> list[Frame]:
        out = []
        for f in fs:
            x, y, z = (c if a in axes else None for a, c in enumerate(f.counts))
            out.append(Frame(f.seq, f.t_us, (x, y, z), f.temp))
        return out

    one = fitted(base, (0,))
    out.append(Case("one_gyro", "eight frames of a board with one gyro (x): y and z not fitted",
                    b"".join(f.encode(fmt) for f in one), one, zero_counters(frames=8, axes_mismatch=0), board=(0,)))
    two = fitted(base, (0, 2))
    out.append(Case("two_gyro", "eight frames of a board with two gyros (x, z): y not fitted",
                    b"".join(f.encode(fmt) for f in two), two, zero_counters(frames=8, axes_mismatch=0), board=(0, 2)))
    mix = two[:3] + fitted(base[3:4], (0,)) + two[4:6] + base[6:7] + two[7:]
    out.append(Case("fitted_mismatch", "an x, z board whose frame 4 says z is not fitted (z lost: NaN, "
                    "NOT_FINITE) and whose frame 7 says y is (y ignored: the board has none)",
                    b"".join(f.encode(fmt) for f in mix), mix, zero_counters(frames=8, axes_mismatch=2),
                    board=(0, 2)))
    return out


def expected(case: Case, fmt: str) -> dict[str, object]:
    def rate(f: Frame, a: int) -> float | None:
        c = f.counts[a]
        return None if c is None or a not in case.board else rate_rad_s(c)

    def flags(k: int, f: Frame) -> int:
        lost = any(f.counts[a] is None for a in case.board)  # a channel of the board missing
        return TEMP_VALID | (GAP_BEFORE if k in case.gap_before else 0) | (NOT_FINITE if lost else 0)

    samples: dict[str, object] = {
        "seq": [f.seq for f in case.good],
        "t_us": [f.t_us for f in case.good],
        "counts": [[0 if c is None else c for c in f.counts] for f in case.good],
        "temp_count": [f.temp for f in case.good],
        "rate_rad_s": [[rate(f, a) for a in range(3)] for f in case.good],
        "temp_c": [temp_c(f.temp) for f in case.good],
        "flags": [flags(k, f) for k, f in enumerate(case.good)],
    }
    doc: dict[str, object] = {
        "format": fmt,
        "case": case.name,
        "description": case.description,
        "bytes": len(case.data),
        "counters": case.counters,
        "samples": samples,
    }
    if case.board != (0, 1, 2) or any(f.absent for f in case.good):
        samples["absent"] = [f.absent for f in case.good]
        doc["axes"] = list(case.board)
    return doc


def main() -> None:
    for fmt in ("binary", "ascii"):
        for case in cases(fmt):
            stem = HERE / f"{fmt}_{case.name}"
            stem.with_suffix(".bin").write_bytes(case.data)
            text = json.dumps(expected(case, fmt), indent=1)
            stem.with_suffix(".json").write_text(text + "\n")


if __name__ == "__main__":
    main()
