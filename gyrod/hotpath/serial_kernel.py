"""The ADXRS300 serial decoder of the hot path: the names of
:mod:`gyrod.drivers.adxrs300.serial_kernel` (the kernels, their state and counter layouts) and
:class:`~gyrod.drivers.adxrs300.StreamDecoder` (its host, also as ``CompiledStreamDecoder``),
for the hot-path modules that import them from here.  No code of its own.
"""

from __future__ import annotations

from gyrod.drivers.adxrs300.decoder import StreamDecoder, WireFormat, prepare
from gyrod.drivers.adxrs300.serial_kernel import (
    CARRY_BYTES,
    MIN_ASCII_RECORD,
    N_COUNTERS,
    N_STATE,
    SerialCounter,
    SerialFormat,
    SerialState,
    decode_serial,
    finish_serial,
    model_arrays,
    new_state,
    parse_frames,
    required_capacity,
    unwrap_nearest,
)

#: the decoder whose every call is one kernel call (the same class as StreamDecoder)
CompiledStreamDecoder = StreamDecoder

__all__ = [
    "CARRY_BYTES",
    "MIN_ASCII_RECORD",
    "N_COUNTERS",
    "N_STATE",
    "CompiledStreamDecoder",
    "SerialCounter",
    "SerialFormat",
    "SerialState",
    "StreamDecoder",
    "WireFormat",
    "decode_serial",
    "finish_serial",
    "model_arrays",
    "new_state",
    "parse_frames",
    "prepare",
    "required_capacity",
    "unwrap_nearest",
]
