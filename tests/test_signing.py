"""MAVLink 2 signing: key files, signed output, and input verification that one forged
packet cannot silence (the pymavlink 2.4.50 lock-out, docs/operations.md).

Everything goes over real UDP on 127.0.0.1; the reference verifier is plain pymavlink
with ``setup_signing`` (and ``hashlib`` for the passphrase)."""

from __future__ import annotations

import hashlib
import os
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from e2e_util import free_udp_port

from gyrod.drivers.mavlink_in import ImuMessage, ImuSource, MavlinkDriver
from gyrod.errors import ConfigError
from gyrod.mavlink import dialect as mav
from gyrod.mavlink.signing import (
    NEW_STREAM_WINDOW,
    TIMESTAMP_UNITS_PER_S,
    SignatureGuard,
    key_from_passphrase,
    load_key,
    setup_outgoing,
)
from gyrod.outputs.mavout import MavlinkSink

KEY = hashlib.sha256(b"gyrod test key").digest()
WRONG = hashlib.sha256(b"not the key").digest()
HIGHRES = ImuSource(message=ImuMessage.HIGHRES_IMU)


def encoder(key: bytes | None, sysid: int = 1, compid: int = 1, link_id: int = 0) -> Any:
    enc = mav.common.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        setup_outgoing(enc, key, link_id)
    return enc


def highres(enc: Any, t_us: int, v1: bool = False) -> bytes:
    msg = enc.highres_imu_encode(t_us, 0, 0, 0, 0.01, -0.02, 0.03, 0, 0, 0, 0, 0, 0, 25.0, 0x1038, 0)
    data: bytes = msg.pack(enc, force_mavlink1=v1)
    enc.seq = (enc.seq + 1) % 256
    return data


def plain_receiver(port: int, key: bytes) -> Any:
    conn = mav.mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    conn.setup_signing(key, sign_outgoing=False)
    return conn


def plain_highres(conn: Any, quiet_s: float = 0.3) -> list[int]:
    """HIGHRES_IMU time_usec values plain pymavlink accepts, until quiet for quiet_s."""
    got: list[int] = []
    while True:
        m = conn.recv_match(type="HIGHRES_IMU", blocking=True, timeout=quiet_s)
        if m is None:
            return got
        got.append(int(m.time_usec))


def driver_times(drv: MavlinkDriver, want: int, timeout_s: float = 3.0) -> list[int]:
    got: list[int] = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and len(got) < want:
        got += drv.read_block(0.05).t_us.tolist()
    got += drv.read_block(0.2).t_us.tolist()  # nothing more may come
    return got


@pytest.fixture
def driver() -> Any:
    port = free_udp_port()
    drv = MavlinkDriver(f"udpin:127.0.0.1:{port}", HIGHRES, signing_key=KEY, heartbeat_hz=0)
    drv.open()
    yield drv, port
    drv.close()


def test_one_forged_future_packet_locks_plain_pymavlink_out_but_not_gyrod(driver: Any) -> None:
    drv, p_gyrod = driver
    p_plain = free_udp_port()
    plain = plain_receiver(p_plain, KEY)
    genuine = encoder(KEY)
    forger = encoder(WRONG)  # same system, component and link id as the genuine sender
    forger.signing.timestamp = genuine.signing.timestamp + 1000 * TIMESTAMP_UNITS_PER_S
    frames = ([highres(genuine, 1000 * k) for k in range(10)] + [highres(forger, 999_999)]
              + [highres(genuine, 1000 * k) for k in range(10, 30)])
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for f in frames:
            tx.sendto(f, ("127.0.0.1", p_gyrod))
            tx.sendto(f, ("127.0.0.1", p_plain))
            time.sleep(0.001)
        got = driver_times(drv, 30)
        plain_got = plain_highres(plain)
    finally:
        tx.close()
        plain.close()
    expected = [1000 * k for k in range(30)]
    # plain pymavlink learned the forged timestamp before checking: the genuine stream is gone
    assert plain_got == expected[:10]
    assert plain.mav.signing.badsig_count == 21
    # gyrod: the forged packet is rejected and counted, the genuine stream keeps flowing
    assert got == expected
    assert drv.counters.bad_signature == 1
    assert drv.counters.replayed == 0 and drv.counters.unsigned == 0


def test_unsigned_wrong_key_replayed_and_corrupt_frames_are_rejected_and_counted(driver: Any) -> None:
    drv, port = driver
    genuine = encoder(KEY)
    first = highres(genuine, 1000)
    corrupt = bytearray(highres(genuine, 1500))
    corrupt[12] ^= 0x40  # payload bit flip: CRC fails, not a frame
    sends = [
        first,
        highres(encoder(None), 2000),  # unsigned MAVLink 2
        highres(encoder(None), 2100, v1=True),  # MAVLink 1 (never signed)
        highres(encoder(WRONG), 3000),  # wrong key, fresh timestamp
        first,  # replay of a genuine packet
        bytes(corrupt),
        highres(genuine, 4000),
    ]
    stale = encoder(KEY, sysid=7)  # a new stream whose timestamp is over a minute old
    stale.signing.timestamp -= NEW_STREAM_WINDOW + 10 * TIMESTAMP_UNITS_PER_S
    sends.append(highres(stale, 5000))
    sends.append(highres(genuine, 6000))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for f in sends:
            tx.sendto(f, ("127.0.0.1", port))
        got = driver_times(drv, 3)
    finally:
        tx.close()
    assert got == [1000, 4000, 6000]
    c = drv.counters
    assert (c.unsigned, c.bad_signature, c.replayed) == (2, 1, 2)
    assert drv._guard is not None and drv._guard.counters.junk_bytes == len(corrupt)


def test_guard_on_a_byte_stream_split_anywhere() -> None:
    """A stream transport (TCP, serial) may cut frames anywhere: same verdicts."""
    genuine = encoder(KEY)
    stream = b"".join([highres(genuine, 10 * k) for k in range(1, 6)] + [highres(encoder(WRONG), 99)]
                      + [b"\x00\xfd\x01junk"] + [highres(genuine, 100)])
    for step in (1, 3, 7, 64):
        guard = SignatureGuard(KEY)
        out = b"".join(guard.filter(stream[i:i + step]) for i in range(0, len(stream), step))
        parser = mav.mavutil.mavlink.MAVLink(None)
        times = [m.time_usec for m in parser.parse_buffer(out) or []]
        assert times == [10, 20, 30, 40, 50, 100], step
        assert guard.counters.accepted == 6 and guard.counters.bad_signature == 1


def test_output_and_driver_heartbeat_are_signed() -> None:
    p_ok, p_wrong = free_udp_port(), free_udp_port()
    ok, wrong = plain_receiver(p_ok, KEY), plain_receiver(p_wrong, WRONG)
    sinks = [MavlinkSink(f"udpout:127.0.0.1:{p}", signing_key=KEY) for p in (p_ok, p_wrong)]
    try:
        for s in sinks:
            assert s.send_samples([1, 2, 3], [[0.1, 0.2, 0.3]] * 3) == 3
        got_ok, got_wrong = plain_highres(ok), plain_highres(wrong)
    finally:
        for s in sinks:
            s.close()
        wrong.close()
        ok.close()
    assert got_ok == [1, 2, 3] and ok.mav.signing.goodsig_count == 3
    assert got_wrong == [] and wrong.mav.signing.badsig_count == 3

    # the input driver's HEARTBEAT to the sender, checked by a pymavlink peer that requires signing
    p_in = free_udp_port()
    drv = MavlinkDriver(f"udpin:127.0.0.1:{p_in}", HIGHRES, signing_key=KEY, heartbeat_hz=1.0)
    peer = mav.mavutil.mavlink_connection(f"udpout:127.0.0.1:{p_in}", source_system=1, source_component=1)
    peer.setup_signing(KEY, sign_outgoing=True, link_id=0)
    drv.open()
    try:
        peer.mav.highres_imu_send(7, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 25.0, 0x1038, 0)
        assert driver_times(drv, 1) == [7]
        hb = peer.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
    finally:
        drv.close()
        peer.close()
    assert hb is not None and hb.get_signed()
    assert peer.mav.signing.goodsig_count >= 1


def test_key_file(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    raw.chmod(0o600)
    assert load_key(raw) == KEY
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    phrase.chmod(0o400)
    assert load_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    assert key_from_passphrase("x") == hashlib.sha256(b"x").digest()
    for mode in (0o640, 0o604, 0o620):
        raw.chmod(mode)
        with pytest.raises(ConfigError, match="chmod 600"):
            load_key(raw)
    empty = tmp_path / "empty.key"
    empty.write_bytes(b"\n")
    empty.chmod(0o600)
    with pytest.raises(ConfigError, match="empty"):
        load_key(empty)
    with pytest.raises(ConfigError, match="cannot open"):
        load_key(tmp_path / "missing.key")
    link = tmp_path / "link.key"
    os.symlink(raw, link)
    raw.chmod(0o600)
    with pytest.raises(ConfigError, match="cannot open"):
        load_key(link)  # O_NOFOLLOW: a key path that is a symlink is not followed
