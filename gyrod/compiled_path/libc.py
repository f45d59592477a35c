"""The C library and CPython calls the compiled loop of :mod:`gyrod.compiled_path.rows_kernel` makes
from compiled code (numba ``ExternalFunction`` declarations; Linux).

Imported only where numba compiles that kernel (the JIT, ``gyrod kernels --build``): a library
built ahead of time holds the calls as symbols the dynamic linker resolves when it is loaded
(libc's and the Python executable's own), so a daemon on built kernels never imports numba.

Pointers are passed as ``uintp`` (an address from ``array.ctypes.data``), which the x86-64 and
AArch64 calling conventions pass exactly as a pointer.  ``errno`` is read through
``__errno_location`` (glibc and musl).  ``save_thread`` / ``restore_thread`` release and take
back the GIL around the kernel's loop (``PyEval_SaveThread`` / ``PyEval_RestoreThread``, what
``numba.njit(nogil=True)`` does), so the refit thread runs while the loop waits or works.
"""

from __future__ import annotations

from typing import Any

from numba import types

#: ``int poll(struct pollfd *fds, nfds_t nfds, int timeout_ms)``
c_poll: Any = types.ExternalFunction("poll", types.int32(types.uintp, types.uint64, types.int32))
#: ``ssize_t read(int fd, void *buf, size_t count)``
c_read: Any = types.ExternalFunction("read", types.intp(types.int32, types.uintp, types.uintp))
#: ``ssize_t recvfrom(int fd, void *buf, size_t len, int flags, struct sockaddr *from, socklen_t *fromlen)``
c_recvfrom: Any = types.ExternalFunction("recvfrom", types.intp(types.int32, types.uintp, types.uintp, types.int32,
                                                                 types.uintp, types.uintp))
#: ``ssize_t send(int fd, const void *buf, size_t len, int flags)``
c_send: Any = types.ExternalFunction("send", types.intp(types.int32, types.uintp, types.uintp, types.int32))
#: ``int clock_gettime(clockid_t clock, struct timespec *ts)`` (timespec: two int64 on LP64)
c_clock_gettime: Any = types.ExternalFunction("clock_gettime", types.int32(types.int32, types.uintp))
#: ``int *__errno_location(void)``
c_errno_location: Any = types.ExternalFunction("__errno_location", types.CPointer(types.int32)())
#: ``PyThreadState *PyEval_SaveThread(void)``: the GIL released
save_thread: Any = types.ExternalFunction("PyEval_SaveThread", types.voidptr())
#: ``void PyEval_RestoreThread(PyThreadState *)``: the GIL taken back
restore_thread: Any = types.ExternalFunction("PyEval_RestoreThread", types.void(types.voidptr))
