"""MAVLink input driver: a real pymavlink sender over UDP on 127.0.0.1 -> MavlinkDriver."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Iterator

import numpy as np
import pytest

from gyrod.drivers.mavlink_in import (
    DeviceLost,
    ImuMessage,
    ImuSource,
    MavlinkDriver,
    RawImuUnits,
    imu_message_to_sample,
    mark_out_of_order,
    message_time_us,
)
from gyrod.errors import ConfigError
from gyrod.mavlink import dialect as mav
from gyrod.samples import SampleBlock, SampleFlag


def _open(source: ImuSource) -> tuple[MavlinkDriver, object]:
    drv = MavlinkDriver("udpin:127.0.0.1:0", source)
    drv.open()
    _, port = drv.local_address()
    sender = mav.open_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    return drv, sender


@pytest.fixture
def link(request: pytest.FixtureRequest) -> Iterator[tuple[MavlinkDriver, object]]:
    drv, sender = _open(request.param)
    yield drv, sender
    drv.close()
    sender.close()  # type: ignore[attr-defined]


def _collect(drv: MavlinkDriver, n: int, timeout_s: float = 3.0) -> SampleBlock:
    blocks: list[SampleBlock] = []
    deadline = time.monotonic() + timeout_s
    while sum(len(b) for b in blocks) < n and time.monotonic() < deadline:
        blocks.append(drv.read_block(0.1))
    # one more short read: nothing extra may arrive
    blocks.append(drv.read_block(0.05))
    return SampleBlock.concat(blocks)


def _settle(drv: MavlinkDriver, sent: int, timeout_s: float = 3.0) -> None:
    """Read until the driver has seen ``sent`` messages (counted, not necessarily IMU)."""
    deadline = time.monotonic() + timeout_s
    c = drv.counters
    while c.messages + c.bad_data < sent and time.monotonic() < deadline:
        drv.read_block(0.05)


RAW = ImuSource(ImuMessage.RAW_IMU)


@pytest.mark.parametrize("link", [RAW], indirect=True)
def test_raw_imu_mrad_s_default(link: tuple[MavlinkDriver, object]) -> None:
    drv, s = link
    gyro = [(-15, 17, 0), (100, -200, 300), (1, 2, 3)]
    for i, (x, y, z) in enumerate(gyro):
        s.mav.raw_imu_send(1_000_000 + 2500 * i, 0, 0, -1000, x, y, z, 0, 0, 0, 0, 2970)  # type: ignore[attr-defined]
    block = _collect(drv, 3)
    assert len(block) == 3
    np.testing.assert_array_equal(block.t_us, [1_000_000, 1_002_500, 1_005_000])
    np.testing.assert_allclose(block.rate_rad_s, np.array(gyro) * 1e-3, rtol=0, atol=1e-15)
    np.testing.assert_allclose(block.temp_c, 29.70)
    assert (block.flags & SampleFlag.TEMP_VALID).all()
    assert drv.counters.imu_samples == 3
    assert drv.counters.out_of_order == 0


@pytest.mark.parametrize(
    "link",
    [ImuSource(ImuMessage.RAW_IMU, raw_units=RawImuUnits.COUNTS, counts_to_rad_s=1.0e-4)],
    indirect=True,
)
def test_raw_imu_counts_scale(link: tuple[MavlinkDriver, object]) -> None:
    drv, s = link
    s.mav.raw_imu_send(5_000, 0, 0, 0, 1000, -2000, 32767, 0, 0, 0, 0, 0)  # type: ignore[attr-defined]
    block = _collect(drv, 1)
    assert len(block) == 1
    np.testing.assert_allclose(block.rate_rad_s[0], [0.1, -0.2, 3.2767], rtol=1e-12)
    assert math.isnan(block.temp_c[0])  # temperature 0 = the IMU provides none
    assert not (block.flags & SampleFlag.TEMP_VALID).any()


@pytest.mark.parametrize("link", [ImuSource(ImuMessage.RAW_IMU, instance=1, system_id=1)],
                         indirect=True)
def test_raw_imu_instance_and_system_selection(link: tuple[MavlinkDriver, object]) -> None:
    drv, s = link
    s.mav.raw_imu_send(1000, 0, 0, 0, 1, 1, 1, 0, 0, 0, 0, 0)  # type: ignore[attr-defined]
    s.mav.raw_imu_send(2000, 0, 0, 0, 2, 2, 2, 0, 0, 0, 1, 0)  # type: ignore[attr-defined]
    s.mav.srcSystem = 7  # type: ignore[attr-defined]
    s.mav.raw_imu_send(3000, 0, 0, 0, 3, 3, 3, 0, 0, 0, 1, 0)  # type: ignore[attr-defined]
    s.mav.srcSystem = 1  # type: ignore[attr-defined]
    s.mav.attitude_send(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # type: ignore[attr-defined]
    _settle(drv, 4)
    block = drv.read_block(0.05)
    c = drv.counters
    assert c.messages == 4
    assert c.imu_samples == 1
    assert c.wrong_source == 2
    assert c.other_messages == 1
    # the single block that held the sample was taken by _settle; check via counters and
    # a fresh send
    assert len(block) == 0
    s.mav.raw_imu_send(4000, 0, 0, 0, 4, 5, 6, 0, 0, 0, 1, 0)  # type: ignore[attr-defined]
    got = _collect(drv, 1)
    np.testing.assert_array_equal(got.t_us, [4000])
    np.testing.assert_allclose(got.rate_rad_s[0], [0.004, 0.005, 0.006])


@pytest.mark.parametrize("link", [ImuSource(ImuMessage.SCALED_IMU, instance=1)], indirect=True)
def test_scaled_imu2_instance_selection(link: tuple[MavlinkDriver, object]) -> None:
    drv, s = link
    m = s.mav  # type: ignore[attr-defined]
    for k in range(4):
        m.scaled_imu_send(100 + k, 0, 0, 0, 10, 10, 10, 0, 0, 0, 0)
        m.scaled_imu2_send(100 + k, 0, 0, 0, 20 + k, -20, 21, 0, 0, 0, 4510)
        m.scaled_imu3_send(100 + k, 0, 0, 0, 30, 30, 30, 0, 0, 0, 0)
    block = _collect(drv, 4)
    assert len(block) == 4
    np.testing.assert_array_equal(block.t_us, [100_000, 101_000, 102_000, 103_000])
    np.testing.assert_allclose(block.rate_rad_s[:, 0], [0.020, 0.021, 0.022, 0.023])
    np.testing.assert_allclose(block.rate_rad_s[:, 1:], [[-0.020, 0.021]] * 4)
    np.testing.assert_allclose(block.temp_c, 45.10)
    assert drv.counters.other_messages == 8  # SCALED_IMU and SCALED_IMU3 are other types


@pytest.mark.parametrize("link", [ImuSource(ImuMessage.HIGHRES_IMU)], indirect=True)
def test_highres_imu_rad_s_and_fields_updated(link: tuple[MavlinkDriver, object]) -> None:
    drv, s = link
    m = s.mav  # type: ignore[attr-defined]
    all_bits = int(mav.HighresImuUpdated.gyro() | mav.HighresImuUpdated.TEMPERATURE)
    m.highres_imu_send(10_000_001, 0, 0, 0, 0.5, -0.25, 1.5, 0, 0, 0, 0, 0, 0, 36.5, all_bits, 0)
    m.highres_imu_send(10_001_001, 0, 0, 0, 0.5, -0.25, 1.5, 0, 0, 0, 0, 0, 0, 36.5,
                       int(mav.HighresImuUpdated.XGYRO | mav.HighresImuUpdated.ZGYRO), 0)
    m.highres_imu_send(10_002_001, 0, 0, 0, 9.0, 9.0, 9.0, 0, 0, 0, 0, 0, 0, 0, all_bits, 2)
    block = _collect(drv, 2)
    assert len(block) == 2
    np.testing.assert_array_equal(block.t_us, [10_000_001, 10_001_001])
    np.testing.assert_allclose(block.rate_rad_s[0], [0.5, -0.25, 1.5])
    assert math.isnan(block.rate_rad_s[1, 1]) and block.rate_rad_s[1, 2] == 1.5
    assert block.temp_c[0] == 36.5 and math.isnan(block.temp_c[1])
    assert block.flags[1] & SampleFlag.NOT_FINITE
    assert drv.counters.wrong_source == 1  # id 2


@pytest.mark.parametrize("link", [RAW], indirect=True)
def test_out_of_order_times_are_flagged_and_counted(link: tuple[MavlinkDriver, object]) -> None:
    drv, s = link
    for t in (1000, 2000, 2000, 1500, 3000):
        s.mav.raw_imu_send(t, 0, 0, 0, 1, 1, 1, 0, 0, 0, 0, 0)  # type: ignore[attr-defined]
    block = _collect(drv, 5)
    ooo = (block.flags & SampleFlag.OUT_OF_ORDER) != 0
    np.testing.assert_array_equal(ooo, [False, False, True, True, False])
    assert drv.counters.out_of_order == 2


def test_mark_out_of_order_across_blocks() -> None:
    f, last = mark_out_of_order(np.array([5, 6], np.int64), 5)
    assert list(f) == [int(SampleFlag.OUT_OF_ORDER), 0] and last == 6


@pytest.mark.parametrize("link", [RAW], indirect=True)
def test_corrupt_frame_is_counted(link: tuple[MavlinkDriver, object]) -> None:
    drv, s = link
    enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=1)
    good = bytearray(enc.raw_imu_encode(1000, 0, 0, 0, 1, 2, 3, 0, 0, 0, 0, 0).pack(enc))
    bad = bytearray(good)
    bad[14] ^= 0xFF  # a payload byte: CRC fails
    s.write(bytes(bad))  # type: ignore[attr-defined]
    s.write(bytes(enc.raw_imu_encode(2000, 0, 0, 0, 1, 2, 3, 0, 0, 0, 0, 0).pack(enc)))  # type: ignore[attr-defined]
    block = _collect(drv, 1)
    assert drv.counters.bad_data == 1
    np.testing.assert_array_equal(block.t_us, [2000])


@pytest.mark.parametrize("link", [RAW], indirect=True)
def test_heartbeat_and_request_hz_reach_the_sender(link: tuple[MavlinkDriver, object]) -> None:
    drv, s = link
    s.mav.heartbeat_send(1, 3, 0, 0, 4)  # type: ignore[attr-defined]  # we announce ourselves
    _settle(drv, 1)
    drv.read_block(0.01)
    hb = s.recv_match(type="HEARTBEAT", blocking=True, timeout=2)  # type: ignore[attr-defined]
    assert hb is not None
    assert hb.type == mav.MavType.ONBOARD_CONTROLLER
    assert hb.autopilot == mav.MavAutopilot.INVALID
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 191
    assert drv.counters.heartbeats_sent >= 1
    drv.request_hz(400.0)
    cmd = s.recv_match(type="COMMAND_LONG", blocking=True, timeout=2)  # type: ignore[attr-defined]
    assert cmd is not None
    assert cmd.command == mav.MavCmd.SET_MESSAGE_INTERVAL
    assert cmd.param1 == mav.MsgId.RAW_IMU == 27
    assert cmd.param2 == 2500.0


def test_tcp_close_raises_device_lost() -> None:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    drv = MavlinkDriver(f"tcp:127.0.0.1:{port}", RAW, heartbeat_hz=0)
    drv.open()
    peer, _ = srv.accept()
    try:
        enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=1)
        peer.sendall(enc.raw_imu_encode(1000, 0, 0, 0, 7, 8, 9, 0, 0, 0, 0, 0).pack(enc))
        block = _collect(drv, 1)
        np.testing.assert_array_equal(block.t_us, [1000])
        peer.close()
        with pytest.raises(DeviceLost):
            for _ in range(50):
                drv.read_block(0.1)
    finally:
        drv.close()
        srv.close()


def test_pure_decode_and_config_errors() -> None:
    enc = mav.common.MAVLink(None, srcSystem=3, srcComponent=4)
    dec = mav.common.MAVLink(None)
    msg = dec.parse_char(enc.raw_imu_encode(77, 0, 0, 0, 1000, 0, -1000, 0, 0, 0, 0, 1).pack(enc))
    got = imu_message_to_sample(msg, ImuSource(system_id=3, component_id=4))
    assert got is not None
    assert got[0] == 77 and got[1] == (1.0, 0.0, -1.0) and got[2] == pytest.approx(0.01)
    assert imu_message_to_sample(msg, ImuSource(component_id=5)) is None
    assert imu_message_to_sample(msg, ImuSource(ImuMessage.HIGHRES_IMU)) is None
    with pytest.raises(ConfigError):
        ImuSource(ImuMessage.SCALED_IMU, instance=3)
    with pytest.raises(ConfigError):
        ImuSource(raw_units=RawImuUnits.COUNTS)


def test_message_time_is_the_sensor_time_of_selected_messages_only() -> None:
    enc = mav.common.MAVLink(None, srcSystem=3, srcComponent=4)
    dec = mav.common.MAVLink(None)
    raw1 = dec.parse_char(enc.raw_imu_encode(77, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0).pack(enc))  # id 1
    scaled2 = dec.parse_char(enc.scaled_imu2_encode(1234, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc))
    assert message_time_us(raw1, ImuSource(instance=1)) == 77
    assert message_time_us(raw1, ImuSource(instance=0)) is None  # another IMU
    assert message_time_us(raw1, ImuSource(instance=1, system_id=9)) is None  # another sender
    assert message_time_us(scaled2, ImuSource(ImuMessage.SCALED_IMU, instance=1)) == 1_234_000
    assert message_time_us(scaled2, ImuSource(ImuMessage.SCALED_IMU, instance=0)) is None  # SCALED_IMU
    assert ImuSource(ImuMessage.SCALED_IMU, instance=1).selects("SCALED_IMU2", 0, 3, 4)


def test_listening_urls_default_to_loopback_and_wildcards_are_recognised() -> None:
    from gyrod.drivers.mavlink_in import listens_on_all_interfaces, normalize_listen_url

    assert normalize_listen_url("udpin:14550") == "udpin:127.0.0.1:14550"
    assert normalize_listen_url("udpin::14550") == "udpin:127.0.0.1:14550"
    assert normalize_listen_url("udpin:10.1.2.3:14550") == "udpin:10.1.2.3:14550"
    assert normalize_listen_url("udpout:host:14550") == "udpout:host:14550"
    assert listens_on_all_interfaces("udpin:0.0.0.0:14550")
    assert listens_on_all_interfaces("tcpin:[::]:5760")
    assert not listens_on_all_interfaces("udpin:127.0.0.1:14550")
