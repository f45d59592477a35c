"""Which MAVLink IMU messages a reader takes, and their gyro units: the selection shared by the
live driver (:mod:`gyrod.drivers.mavlink_in`), the tlog reader and the compiled RAW_IMU parser
(:mod:`gyrod.hotpath.mavlink_host`), so that none of them imports another for its types."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from gyrod.errors import ConfigError
from gyrod.mavlink import dialect as mav
from gyrod.samples import ALL_AXES, check_axes

#: mrad/s to rad/s: SCALED_IMU's gyro unit (and ArduPilot's RAW_IMU's)
_MRAD = 1e-3
_SCALED_TYPES = ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3")


class ImuMessage(enum.Enum):
    """Which IMU message to read.  ``SCALED_IMU`` covers SCALED_IMU2/3 via the instance."""

    RAW_IMU = "RAW_IMU"
    SCALED_IMU = "SCALED_IMU"
    HIGHRES_IMU = "HIGHRES_IMU"


class RawImuUnits(enum.Enum):
    """Units of RAW_IMU gyro fields."""

    MRAD_S = "mrad_s"  #: ArduPilot: RAW_IMU carries SCALED_IMU units (mrad/s)
    COUNTS = "counts"  #: true raw counts; needs ``ImuSource.counts_to_rad_s``


@dataclass(frozen=True, slots=True)
class ImuSource:
    """Which messages are ours: message kind, IMU instance (0-based), sender ids
    (``None`` = any), for RAW_IMU the unit of its gyro fields, and ``axes``, the gyro axes to
    use (ascending indices; the other fields are ignored: those columns are NaN, never a
    defect).  A HIGHRES_IMU whose ``fields_updated`` bit is clear for a used axis gives NaN
    there: a defect of that sample."""

    message: ImuMessage = ImuMessage.RAW_IMU
    instance: int = 0
    system_id: int | None = None
    component_id: int | None = None
    raw_units: RawImuUnits = RawImuUnits.MRAD_S
    counts_to_rad_s: float | None = None
    axes: tuple[int, ...] = ALL_AXES

    def __post_init__(self) -> None:
        try:
            check_axes(self.axes)
        except ValueError as e:
            raise ConfigError(str(e)) from None
        if self.message is ImuMessage.SCALED_IMU and not 0 <= self.instance <= 2:
            raise ConfigError(f"SCALED_IMU instance must be 0, 1 or 2, got {self.instance}")
        if not 0 <= self.instance <= 255:
            raise ConfigError(f"IMU instance must be 0..255, got {self.instance}")
        if self.raw_units is RawImuUnits.COUNTS and not (
            self.counts_to_rad_s is not None and math.isfinite(self.counts_to_rad_s) and self.counts_to_rad_s > 0
        ):
            raise ConfigError("RAW_IMU in counts needs a positive counts_to_rad_s scale")

    @property
    def type_name(self) -> str:
        """The MAVLink message name to read, e.g. ``SCALED_IMU2``."""
        if self.message is ImuMessage.SCALED_IMU:
            return _SCALED_TYPES[self.instance]
        return self.message.value

    @property
    def msg_id(self) -> int:
        return int(mav.MsgId[self.type_name])

    @property
    def rate_scale(self) -> float:
        """Factor from the message's gyro fields to rad/s."""
        if self.message is ImuMessage.HIGHRES_IMU:
            return 1.0
        if self.message is ImuMessage.RAW_IMU and self.raw_units is RawImuUnits.COUNTS:
            assert self.counts_to_rad_s is not None
            return self.counts_to_rad_s
        return _MRAD

    def selects(self, type_name: str, instance: int, system_id: int, component_id: int) -> bool:
        """True when a ``type_name`` message with IMU ``instance`` (its ``id``; ignored for
        SCALED_IMU/2/3, whose instance is the type) from ``system_id`` / ``component_id`` is
        one this source reads."""
        return (type_name == self.type_name
                and (self.message is ImuMessage.SCALED_IMU or instance == self.instance)
                and self.system_id in (None, system_id) and self.component_id in (None, component_id))
