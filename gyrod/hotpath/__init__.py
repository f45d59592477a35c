"""Compiled building blocks of the per-wake-up hot path (``docs/hotpath.md``).

Each kernel is a numba ``@njit(cache=True)`` function over fixed, preallocated arrays, with
all state in explicit arrays the caller owns, and a Python reference it must match bit for
bit (the tests compare them on the golden files, the real recordings and seeded fuzz):

* :mod:`~gyrod.hotpath.serial_kernel`: the ADXRS300 serial decoder (binary and ascii), the
  names of :mod:`gyrod.drivers.adxrs300.serial_kernel`, whose host is
  :class:`gyrod.drivers.adxrs300.StreamDecoder`; reference the readable Python decoder of
  ``tests/adxrs300_reference.py``;
* :mod:`~gyrod.hotpath.ring_kernel`: the ring writes of :class:`gyrod.ring.RingBuffer` and
  of the line search (``LineSearch.push``), called from Python and from the steady state;
* :mod:`~gyrod.hotpath.mavlink_kernel`: the MAVLink 2 HIGHRES_IMU encoder (with signing and a
  numba SHA-256), reference pymavlink as :func:`gyrod.outputs.mavout.encode_highres_imu`
  drives it; and the RAW_IMU frame parser, reference :class:`gyrod.drivers.mavlink_in.MessageSorter`
  over pymavlink's parser (and :class:`gyrod.mavlink.signing.SignatureGuard` with a key);
  :mod:`~gyrod.hotpath.mavlink_host` puts them behind the Python interfaces;
* :mod:`~gyrod.hotpath.crypto`: SHA-256 and MAVLink's CRC in numba;
* :mod:`~gyrod.hotpath.active_kernel`: the pipeline's steady state for ``ms-rate`` (input
  checks, the filter on every axis, the line-search feed, the ring buffer, the output flags),
  reference :meth:`gyrod.pipeline.Pipeline.process`; :mod:`~gyrod.hotpath.active_host` its
  host, owned by the pipeline;
* :mod:`~gyrod.hotpath.warm`: compiles what a run will call before its input opens.

The daemon uses them (``docs/hotpath.md``): the serial driver decodes with the compiled
decoder, the MAVLink sink encodes with the compiled encoder, the pipeline runs its steady
state compiled, and for serial in / MAVLink out the daemon's rows path moves the samples from
the read buffer to the datagrams without a Python object per sample.  The RAW_IMU parser is
not used by the daemon yet (MAVLink input still goes through pymavlink).  Each kernel goes
through :func:`gyrod.estimators.jit.njit`: numba's JIT, or the library ``gyrod kernels
--build`` compiled ahead of time (then numba is not imported).
"""
