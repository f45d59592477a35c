"""The floor of a Python serial -> UDP relay, a reference for ``gyrod bench --e2e``.

``python -m gyrod.lab.relay_floor --port PTY --out udpout:HOST:PORT`` reads ADXRS300 binary
frames from the port with ``select`` + ``os.readv`` and sends, per frame, one HIGHRES_IMU-shaped
datagram carrying the frame's ``t_us`` as ``time_usec`` (no CRC check, no decoding, no filter,
no encoder: a 75-byte template).  It is what any Python daemon with one wake-up per frame pays
on the machine at least (the interpreter's loop, three system calls), so the bench can say how
far gyrod is above it.  Not a product: other arguments are accepted and ignored, so it takes
the daemon's command line.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import socket
import struct
import sys
import tty
from types import FrameType

from gyrod.drivers.adxrs300 import FRAME_LEN

T_US_OFFSET = 6  #: the frame's uint32 ``t_us``, after sync (2), type, length and seq (2)
HIGHRES_IMU_ID = 105
HIGHRES_FRAME = 12 + 63  #: MAVLink 2 header (10) + 63-byte payload + CRC (2)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gyrod.lab.relay_floor", description=__doc__)
    ap.add_argument("--port", required=True, help="the serial port or pty to read")
    ap.add_argument("--out", required=True, help="udpout:HOST:PORT to send to")
    args, _ = ap.parse_known_args(sys.argv[1:] if argv is None else argv)
    scheme, host, port = args.out.split(":")
    if scheme != "udpout":
        ap.error("--out must be udpout:HOST:PORT")
    fd = os.open(args.port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect((host, int(port)))
    buf = bytearray(65536)
    view = memoryview(buf)
    frame = bytearray(HIGHRES_FRAME)
    frame[0], frame[1], frame[7] = 0xFD, 63, HIGHRES_IMU_ID
    stop = [False]

    def on_term(signum: int, where: FrameType | None) -> None:
        del signum, where
        stop[0] = True

    signal.signal(signal.SIGTERM, on_term)
    held = 0
    try:
        while not stop[0]:
            ready, _, _ = select.select([fd], [], [], 0.05)
            if not ready:
                continue
            end = held + os.readv(fd, [view[held:]])
            i = 0
            while end - i >= FRAME_LEN:
                struct.pack_into("<Q", frame, 10, struct.unpack_from("<I", buf, i + T_US_OFFSET)[0])
                sock.send(frame)
                i += FRAME_LEN
            buf[: end - i] = buf[i:end]
            held = end - i
    finally:
        os.close(fd)
        sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
