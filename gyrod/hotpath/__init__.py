"""Compiled building blocks of the per-wake-up hot path (``docs/hotpath.md``).

Each kernel is a numba ``@njit(cache=True)`` function over fixed, preallocated arrays, with
all state in explicit arrays the caller owns; where a kernel implements a rule, the Python
path calls that kernel (one implementation per rule), and the tests check it against an
independent reference (pymavlink's bytes, the golden files, the readable decoder of
``tests/adxrs300_reference.py``, real recordings, seeded fuzz):

* :mod:`~gyrod.hotpath.mavlink_kernel`: the MAVLink 2 HIGHRES_IMU encoder (with signing and a
  numba SHA-256), reference pymavlink as :func:`gyrod.outputs.mavout.encode_highres_imu`
  drives it; and the RAW_IMU frame parser, reference :class:`gyrod.drivers.mavlink_in.MessageSorter`
  over pymavlink's parser (and :class:`gyrod.mavlink.signing.SignatureGuard` with a key);
  :mod:`~gyrod.hotpath.mavlink_host` puts them behind the Python interfaces;
* :mod:`~gyrod.hotpath.crypto`: SHA-256 and MAVLink's CRC in numba;
* :mod:`~gyrod.hotpath.active_kernel`: the pipeline's steady state for ``ms-rate`` (input
  checks, the filter on every axis, the line-search feed, the ring buffer, the output flags),
  reference the pipeline's block path (:class:`gyrod.pipeline.active.ActiveStage`);
  :mod:`~gyrod.hotpath.active_host` its host, owned by the pipeline.

The ring writers are :mod:`gyrod.estimators.ring_kernel`, the serial decoder
:mod:`gyrod.drivers.adxrs300.serial_kernel`; :mod:`gyrod.compiled_path` joins these components
into the daemon's compiled loop.

Each kernel goes through :func:`gyrod.estimators.jit.njit`: numba's JIT, or the library
``gyrod kernels --build`` compiled ahead of time (then numba is not imported).
"""
