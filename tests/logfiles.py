"""Tiny writers of ULog and DataFlash files for the reader tests (not gyrod code: they follow
the published formats directly, so that gyrod's readers and the independent references
pyulog / pymavlink's DFReader can both be run on files with known content)."""

from __future__ import annotations

import struct

import numpy as np

ULOG_MAGIC = b"ULog\x01\x12\x35"


def ulog_message(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def ulog_file(formats: list[str], subscriptions: list[tuple[int, int, str]],
              data: list[tuple[int, bytes]], info: dict[str, str] | None = None) -> bytes:
    """A ULog (version 1): flag bits, ``F`` per format, ``I`` per info string, then ``A`` per
    (multi_id, msg_id, topic) and ``D`` per (msg_id, packed fields), in the order given."""
    out = ULOG_MAGIC + b"\x01" + struct.pack("<Q", 1_000)
    out += ulog_message("B", bytes(40))
    for f in formats:
        out += ulog_message("F", f.encode())
    for k, v in (info or {}).items():
        key = f"char[{len(v)}] {k}".encode()
        out += ulog_message("I", bytes([len(key)]) + key + v.encode())
    for multi, mid, name in subscriptions:
        out += ulog_message("A", struct.pack("<BH", multi, mid) + name.encode())
    for mid, payload in data:
        out += ulog_message("D", struct.pack("<H", mid) + payload)
    return out


DF_HEAD = b"\xa3\x95"
_DF_STRUCT = {"Q": "Q", "B": "B", "f": "f", "I": "I", "H": "H", "n": "4s", "N": "16s", "Z": "64s",
              "b": "b", "h": "h", "i": "i", "q": "q", "d": "d"}


def df_struct(codes: str) -> str:
    return "<" + "".join(_DF_STRUCT[c] for c in codes)


def df_fmt(type_id: int, name: str, codes: str, columns: str) -> bytes:
    """The FMT message defining ``name``."""
    length = 3 + struct.calcsize(df_struct(codes))
    return DF_HEAD + bytes([128]) + struct.pack("<BB4s16s64s", type_id, length, name.encode(),
                                                codes.encode(), columns.encode())


def df_fmt_of_fmt() -> bytes:
    return DF_HEAD + bytes([128]) + struct.pack("<BB4s16s64s", 128, 89, b"FMT", b"BBnNZ",
                                                b"Type,Length,Name,Format,Columns")


def df_message(type_id: int, codes: str, *values: object) -> bytes:
    return DF_HEAD + bytes([type_id]) + struct.pack(df_struct(codes), *values)


def ulog_offsets(raw: bytes) -> list[tuple[int, int, int]]:
    """(offset, size, type) of every message of a well-formed ULog, walking its framing."""
    out, i = [], 16
    while i + 3 <= len(raw):
        size, kind = struct.unpack_from("<HB", raw, i)
        out.append((i, size, kind))
        i += 3 + size
    return out


def df_offsets(raw: bytes) -> list[tuple[int, int, int]]:
    """(offset, length, type) of every message of a well-formed DataFlash log (lengths from
    its FMT messages, type 128 being 89 bytes long)."""
    lengths, out, i = {128: 89}, [], 0
    while i + 3 <= len(raw) and raw[i:i + 2] == DF_HEAD and raw[i + 2] in lengths:
        kind = raw[i + 2]
        if kind == 128:
            lengths[raw[i + 3]] = raw[i + 4]
        out.append((i, lengths[kind], kind))
        i += lengths[kind]
    return out


ULOG_TYPES = b"BFIMPQARDLCSO"
DF_CODES = b"bBhHiIfdqQnNZcCeELMa"


def damage_ulog(raw: bytes, rng: np.random.Generator) -> bytes:
    """``raw`` (a well-formed ULog) with one message damaged, chosen by type first so that
    rare types are hit too: shrunk (often to 0-3 bytes; framing kept), retyped, or bit-flipped."""
    msgs = ulog_offsets(raw)
    kinds = sorted({m[2] for m in msgs})
    kind0 = kinds[int(rng.integers(len(kinds)))]
    pool = [m for m in msgs if m[2] == kind0]
    off, size, kind = pool[int(rng.integers(len(pool)))]
    b = bytearray(raw)
    op = int(rng.integers(3))
    if op == 0:
        k = int(rng.integers(0, max(min(size, 4) if rng.random() < 0.5 else size, 1)))
        b[off:off + 3 + size] = struct.pack("<HB", k, kind) + raw[off + 3:off + 3 + k]
    elif op == 1:
        b[off + 2] = ULOG_TYPES[int(rng.integers(len(ULOG_TYPES)))]
    elif size:
        for _ in range(int(rng.integers(1, 8))):
            b[off + 3 + int(rng.integers(size))] ^= 1 << int(rng.integers(8))
    return bytes(b)


def damage_dataflash(raw: bytes, rng: np.random.Generator) -> bytes:
    """``raw`` (a well-formed DataFlash log) with one message damaged: a FMT's codes or
    columns, a message's type byte, or payload bits."""
    msgs = df_offsets(raw)
    b = bytearray(raw)
    op = int(rng.integers(3))
    if op == 0:
        fmts = [m for m in msgs if m[2] == 128]
        off = fmts[int(rng.integers(len(fmts)))][0]
        if rng.random() < 0.5:  # a code replaced, or the codes cut short
            b[off + 9 + int(rng.integers(16))] = DF_CODES[int(rng.integers(len(DF_CODES)))] if rng.random() < 0.5 else 0
        else:  # a column name split or cut short
            b[off + 25 + int(rng.integers(64))] = ord(",") if rng.random() < 0.5 else 0
    elif op == 1:
        b[msgs[int(rng.integers(len(msgs)))][0] + 2] = int(rng.integers(256))
    else:
        off, length, _ = msgs[int(rng.integers(len(msgs)))]
        for _ in range(int(rng.integers(1, 8))):
            b[off + 3 + int(rng.integers(length - 3))] ^= 1 << int(rng.integers(8))
    return bytes(b)
