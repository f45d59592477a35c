"""Tiny writers of ULog and DataFlash files for the reader tests (not gyrod code: they follow
the published formats directly, so that gyrod's readers and the independent references
pyulog / pymavlink's DFReader can both be run on files with known content)."""

from __future__ import annotations

import struct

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
