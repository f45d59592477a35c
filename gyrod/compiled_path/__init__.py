"""The compiled path: a run's input, steady state and MAVLink output as one object.

:func:`gyrod.compiled_path.rows_host.compiled_path` chooses it once, when the daemon's
endpoints open (input kind x method x outputs): a :class:`~gyrod.compiled_path.rows_host.RowsStep`
joins a decoder component (the ADXRS300 serial decoder, or RAW_IMU datagrams through the
compiled parser), the pipeline's compiled steady state and the HIGHRES_IMU encoder, and runs
the wake-ups in one compiled loop (:mod:`~gyrod.compiled_path.rows_kernel`: ``poll``, ``read``,
the fused decode-filter-encode step, ``send``; the C calls in :mod:`~gyrod.compiled_path.libc`).
Rows the steady state refuses go back to the block path.  :mod:`~gyrod.compiled_path.warm`
compiles what a run will call before its input opens.

It sits above the components it joins (``gyrod.drivers``, ``gyrod.hotpath``,
``gyrod.pipeline``, ``gyrod.outputs``), which never import it (``docs/hotpath.md``).
"""
