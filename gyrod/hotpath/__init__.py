"""Compiled building blocks of the per-wake-up hot path (issue 10; ``docs/hotpath.md``).

Each kernel is a numba ``@njit(cache=True)`` function over fixed, preallocated arrays, with
all state in explicit arrays the caller owns, and a Python reference it must match bit for
bit (the tests compare them on the golden files, the real recordings and seeded fuzz):

* :mod:`~gyrod.hotpath.serial_kernel`: the ADXRS300 serial decoder (binary and ascii),
  reference :class:`gyrod.drivers.adxrs300.StreamDecoder`;
* :mod:`~gyrod.hotpath.mavlink_kernel`: the MAVLink 2 HIGHRES_IMU encoder (with signing and a
  numba SHA-256), reference pymavlink as :func:`gyrod.outputs.mavout.encode_highres_imu`
  drives it; and the RAW_IMU frame parser, reference :class:`gyrod.drivers.mavlink_in.MessageSorter`
  over pymavlink's parser (and :class:`gyrod.mavlink.signing.SignatureGuard` with a key);
  :mod:`~gyrod.hotpath.mavlink_host` puts them behind the Python interfaces;
* :mod:`~gyrod.hotpath.crypto`: SHA-256 and MAVLink's CRC in numba.

Nothing here is wired into the daemon yet.  Importing a kernel module compiles nothing (numba
compiles on the first call, or loads its cache); it imports numba and the modules named above
whose constants it shares, so the daemon must import this package lazily, as it does the
drivers.
"""
