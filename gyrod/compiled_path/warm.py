"""Compile (or load from the cache, or from the library built ahead of time) the hot-path
kernels a daemon run will call, before its input opens: a kernel compiled on its first call
would stall the input for seconds (a serial port's buffer overflows meanwhile)."""

from __future__ import annotations


def prepare_run(*, serial: bool, mavlink_out: bool, ms_rate: bool, mavlink_in: bool = False) -> None:
    """``serial``: the ADXRS300 decoder; ``mavlink_out``: the HIGHRES_IMU encoder;
    ``ms_rate``: the pipeline's compiled steady state; ``mavlink_in``: the RAW_IMU parser;
    an input with either, MAVLink out and ``ms_rate``: the fused calls of
    :mod:`gyrod.compiled_path.rows_kernel` too.  Always: the ring writers
    (:mod:`gyrod.estimators.ring_kernel`), which every pipeline calls."""
    from gyrod.estimators.ring_kernel import prepare as prepare_ring  # noqa: PLC0415

    prepare_ring()
    if mavlink_in:
        from gyrod.hotpath.mavlink_host import prepare_parser  # noqa: PLC0415

        prepare_parser()
    if serial:
        from gyrod.drivers.adxrs300.decoder import prepare as prepare_serial  # noqa: PLC0415

        prepare_serial()
    if mavlink_out:
        from gyrod.hotpath.mavlink_host import prepare_encoder  # noqa: PLC0415

        prepare_encoder()
    if ms_rate:
        from gyrod.hotpath.active_host import prepare as prepare_active  # noqa: PLC0415

        prepare_active()
    if (serial or mavlink_in) and mavlink_out and ms_rate:
        from gyrod.compiled_path.rows_host import available  # noqa: PLC0415
        from gyrod.compiled_path.rows_host import prepare as prepare_rows  # noqa: PLC0415

        if available():
            prepare_rows()
