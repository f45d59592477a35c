"""SHA-256 and MAVLink's X.25 CRC as numba functions, for the MAVLink kernels.

* :func:`sha256_into`: FIPS 180-4 SHA-256 of ``buf[:n]``, padding written in place into the
  same scratch buffer (which must hold :func:`padded_len` bytes), digest bytes into ``out``.
  MAVLink 2 signing needs ``sha256(secret_key + frame up to the timestamp)[:6]``; the tests
  check it against :mod:`hashlib` for every message length from 0 to 400 bytes.
* :func:`x25_crc`: CRC-16/MCRF4XX as MAVLink computes it (init 0xFFFF, the "accumulate"
  step of the C library, as a table), over a byte range, then the message's CRC_EXTRA byte.

Integers are int64 throughout (32-bit words masked), so numba's mixed-sign promotion never
turns a word into a float.  Nothing is allocated.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from gyrod.estimators.jit import njit

#: the ahead-of-time build exports none of these: they are compiled into the MAVLink kernels
#: that call them (called from Python, as the tests do, they run from numba's JIT, or as plain
#: Python where a library is loaded)
AOT_EXPORTS: tuple[str, ...] = ()

U8Array = npt.NDArray[np.uint8]
I64Array = npt.NDArray[np.int64]

_M32 = 0xFFFFFFFF


def _k() -> I64Array:
    k = np.array([
        0x428A2F98, 0x71374491, 0xB5C0FBCF, 0xE9B5DBA5, 0x3956C25B, 0x59F111F1, 0x923F82A4, 0xAB1C5ED5,
        0xD807AA98, 0x12835B01, 0x243185BE, 0x550C7DC3, 0x72BE5D74, 0x80DEB1FE, 0x9BDC06A7, 0xC19BF174,
        0xE49B69C1, 0xEFBE4786, 0x0FC19DC6, 0x240CA1CC, 0x2DE92C6F, 0x4A7484AA, 0x5CB0A9DC, 0x76F988DA,
        0x983E5152, 0xA831C66D, 0xB00327C8, 0xBF597FC7, 0xC6E00BF3, 0xD5A79147, 0x06CA6351, 0x14292967,
        0x27B70A85, 0x2E1B2138, 0x4D2C6DFC, 0x53380D13, 0x650A7354, 0x766A0ABB, 0x81C2C92E, 0x92722C85,
        0xA2BFE8A1, 0xA81A664B, 0xC24B8B70, 0xC76C51A3, 0xD192E819, 0xD6990624, 0xF40E3585, 0x106AA070,
        0x19A4C116, 0x1E376C08, 0x2748774C, 0x34B0BCB5, 0x391C0CB3, 0x4ED8AA4A, 0x5B9CCA4F, 0x682E6FF3,
        0x748F82EE, 0x78A5636F, 0x84C87814, 0x8CC70208, 0x90BEFFFA, 0xA4506CEB, 0xBEF9A3F7, 0xC67178F2,
    ], np.int64)
    k.flags.writeable = False
    return k


_K = _k()  # read-only; frozen into the compiled code
#: scratch words :func:`sha256_into` needs (the message schedule)
SCHEDULE_WORDS = 64


def padded_len(n: int) -> int:
    """Bytes of scratch :func:`sha256_into` needs for an ``n``-byte message."""
    return (n + 9 + 63) // 64 * 64


@njit(cache=True, inline="always")
def _rotr(x: int, n: int) -> int:
    return ((x >> n) | (x << (32 - n))) & _M32


@njit(cache=True)
def sha256_into(buf: U8Array, n: int, w: I64Array, out: U8Array, out_at: int, out_len: int) -> None:
    """SHA-256 of ``buf[:n]``; the first ``out_len`` (<= 32) digest bytes go to
    ``out[out_at:out_at + out_len]``.  ``buf`` is scratch: the padding is written into
    ``buf[n:padded_len(n)]``.  ``w``: int64 scratch of :data:`SCHEDULE_WORDS`."""
    total = (n + 9 + 63) // 64 * 64
    buf[n] = 0x80
    for i in range(n + 1, total - 8):
        buf[i] = 0
    bits = n * 8
    for i in range(8):
        buf[total - 1 - i] = (bits >> (8 * i)) & 0xFF
    h0, h1, h2, h3 = 0x6A09E667, 0xBB67AE85, 0x3C6EF372, 0xA54FF53A
    h4, h5, h6, h7 = 0x510E527F, 0x9B05688C, 0x1F83D9AB, 0x5BE0CD19
    for blk in range(0, total, 64):
        for t in range(16):
            j = blk + 4 * t
            w[t] = (np.int64(buf[j]) << 24) | (np.int64(buf[j + 1]) << 16) | (np.int64(buf[j + 2]) << 8) | buf[j + 3]
        for t in range(16, 64):
            x = w[t - 15]
            y = w[t - 2]
            s0 = _rotr(x, 7) ^ _rotr(x, 18) ^ (x >> 3)
            s1 = _rotr(y, 17) ^ _rotr(y, 19) ^ (y >> 10)
            w[t] = (w[t - 16] + s0 + w[t - 7] + s1) & _M32
        a, b, c, d, e, f, g, h = h0, h1, h2, h3, h4, h5, h6, h7
        for t in range(64):
            s1 = _rotr(e, 6) ^ _rotr(e, 11) ^ _rotr(e, 25)
            ch = (e & f) ^ ((~e & _M32) & g)
            t1 = (h + s1 + ch + _K[t] + w[t]) & _M32
            s0 = _rotr(a, 2) ^ _rotr(a, 13) ^ _rotr(a, 22)
            maj = (a & b) ^ (a & c) ^ (b & c)
            t2 = (s0 + maj) & _M32
            h = g
            g = f
            f = e
            e = (d + t1) & _M32
            d = c
            c = b
            b = a
            a = (t1 + t2) & _M32
        h0 = (h0 + a) & _M32
        h1 = (h1 + b) & _M32
        h2 = (h2 + c) & _M32
        h3 = (h3 + d) & _M32
        h4 = (h4 + e) & _M32
        h5 = (h5 + f) & _M32
        h6 = (h6 + g) & _M32
        h7 = (h7 + h) & _M32
    for i in range(out_len):
        word = i // 4
        if word == 0:
            v = h0
        elif word == 1:
            v = h1
        elif word == 2:
            v = h2
        elif word == 3:
            v = h3
        elif word == 4:
            v = h4
        elif word == 5:
            v = h5
        elif word == 6:
            v = h6
        else:
            v = h7
        out[out_at + i] = (v >> (8 * (3 - i % 4))) & 0xFF


def _x25_table() -> I64Array:
    table = np.zeros(256, np.int64)
    for b in range(256):
        crc = 0
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        table[b] = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    table.flags.writeable = False
    return table


#: the "accumulate" step as a table: crc' = (crc >> 8) ^ T[(crc ^ byte) & 0xFF] (read-only)
_X25 = _x25_table()


@njit(cache=True)
def x25_crc(buf: U8Array, start: int, end: int, extra: int) -> int:
    """MAVLink's CRC (X.25 / CRC-16/MCRF4XX, init 0xFFFF) of ``buf[start:end]``, then the
    byte ``extra`` (the message's CRC_EXTRA); table-driven."""
    crc = 0xFFFF
    for i in range(start, end):
        crc = (crc >> 8) ^ _X25[(crc ^ buf[i]) & 0xFF]
    return (crc >> 8) ^ _X25[(crc ^ extra) & 0xFF]
