"""ADXRS300 sampler-board serial protocol: reference encoder, parsers, stream decoder.

The sampler board (an MCU digitising the ADXRS300 RATEOUT and TEMP pins with an ADC)
sends one record per sample in one of two wire formats (``docs/serial-protocol.md``).
One concern per module:

* :mod:`~gyrod.drivers.adxrs300.protocol`: wire constants, frame layouts, CRC and checksum,
  the reference encoder;
* :mod:`~gyrod.drivers.adxrs300.adc`: the ADC and temperature models (counts to rad/s, deg C);
* :mod:`~gyrod.drivers.adxrs300.serial_kernel`: the compiled framing and decoding (the one
  implementation of the wire format's rules);
* :mod:`~gyrod.drivers.adxrs300.parsers`: the two stateless parsers and
  :class:`DecoderCounters`;
* :mod:`~gyrod.drivers.adxrs300.decoder`: :class:`StreamDecoder` (bytes to
  :class:`~gyrod.samples.SampleBlock`, unwrapping and flags).

This package re-exports every public name, so ``from gyrod.drivers.adxrs300 import X`` is
the documented way in (the decoding names on first use: see :data:`_DECODING`).  Everything
here is pure (no I/O).  One error policy: bad bytes never raise; they are counted in
:class:`DecoderCounters` and skipped.  Every byte fed to a decoder ends up either in a good
frame or in ``junk_bytes`` (after :meth:`StreamDecoder.finish`).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from gyrod.drivers.adxrs300.adc import DEFAULT_ADC_MODEL, DEFAULT_TEMP_MODEL, AdcModel, TempModel
from gyrod.drivers.adxrs300.protocol import (
    CRC_INIT,
    DEFAULT_BAUD,
    FRAME_DTYPE,
    FRAME_LEN,
    FRAME_TYPE_SAMPLE,
    MAX_ASCII_LINE,
    NOT_FITTED_SHIFT,
    PAYLOAD_LEN,
    RAW_FRAME_DTYPE,
    SAMPLE_TYPES,
    SEQ_MOD,
    SYNC,
    TIME_MOD,
    Channel,
    WireFormat,
    crc16_ccitt_false,
    crc16_rows,
    encode_ascii,
    encode_binary,
    encode_binary_many,
    fitted_axes,
    nmea_checksum,
    not_fitted_mask,
    type_byte,
)

if TYPE_CHECKING:
    from gyrod.drivers.adxrs300.decoder import StreamDecoder
    from gyrod.drivers.adxrs300.parsers import Buffer, DecoderCounters, parse_ascii, parse_binary

#: The decoding names and their modules, imported on first use: they load the compiled decoder
#: (numba, or the library built ahead of time), which the encoders and models do not need
#: (``gyrod emulate`` runs without either).
_DECODING = {"StreamDecoder": "decoder", "Buffer": "parsers", "DecoderCounters": "parsers",
             "parse_ascii": "parsers", "parse_binary": "parsers"}


def __getattr__(name: str) -> Any:
    """A decoding name of :data:`_DECODING`, from its module (PEP 562)."""
    module = _DECODING.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)


__all__ = [
    "CRC_INIT",
    "DEFAULT_ADC_MODEL",
    "DEFAULT_BAUD",
    "DEFAULT_TEMP_MODEL",
    "FRAME_DTYPE",
    "FRAME_LEN",
    "FRAME_TYPE_SAMPLE",
    "MAX_ASCII_LINE",
    "NOT_FITTED_SHIFT",
    "PAYLOAD_LEN",
    "RAW_FRAME_DTYPE",
    "SAMPLE_TYPES",
    "SEQ_MOD",
    "SYNC",
    "TIME_MOD",
    "AdcModel",
    "Buffer",
    "Channel",
    "DecoderCounters",
    "StreamDecoder",
    "TempModel",
    "WireFormat",
    "crc16_ccitt_false",
    "crc16_rows",
    "encode_ascii",
    "encode_binary",
    "encode_binary_many",
    "fitted_axes",
    "nmea_checksum",
    "not_fitted_mask",
    "parse_ascii",
    "parse_binary",
    "type_byte",
]
