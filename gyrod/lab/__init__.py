"""The lab: code that runs on a desk, never in the daemon's import closure.

``compare`` (the paper's tables), ``evaluate`` (truth overlays), ``simulate`` (an
ADXRS300-like log), ``emulate`` (a sampler board or flight controller for HIL tests) and the
benchmarks ``e2e_bench``, ``soak`` and ``rerun_bench``.  A test imports :mod:`gyrod.daemon`
in a fresh interpreter and checks that nothing from here is loaded.
"""
