"""Kalibr's ``imu.yaml`` from Allan fits: the noise figures a VIO / camera-IMU calibration needs.

Kalibr (and VINS, OpenVINS, ORB-SLAM3, which read the same file or the same figures) model
each IMU axis as white noise plus a random-walk bias, in continuous time::

    gyroscope_noise_density      sigma_g   rad/s/sqrt(Hz)      white rate noise
    gyroscope_random_walk        sigma_bg  rad/s^2/sqrt(Hz)    bias random walk
    accelerometer_noise_density  sigma_a   m/s^2/sqrt(Hz)
    accelerometer_random_walk    sigma_ba  m/s^3/sqrt(Hz)
    update_rate                  Hz        (Kalibr discretises: sigma_d = sigma sqrt(rate))
    rostopic                     the IMU topic

These are the IEEE Std 952 terms of :mod:`gyrod.analysis.allan`, in SI units:

* noise density = **N** (angle / velocity random walk): ADEV(tau) = N / sqrt(tau), so N is
  the -1/2 line read at tau = 1 s.  gyrod fits N in deg/s/sqrt(Hz): sigma_g = N * pi / 180.
  (From deg/sqrt(h): divide by 60 first.)
* random walk = **K** (rate random walk): ADEV(tau) = K sqrt(tau / 3), the +1/2 line read at
  tau = 3 s.  gyrod fits K in deg/s/sqrt(s) = deg/s^2/sqrt(Hz): sigma_bg = K * pi / 180.
  A record too short to show the +1/2 slope does not constrain K; then the file carries the
  **upper bound** the measured curve allows (``min_tau sqrt(3 AVAR(tau) / tau)``), marked
  so in a comment: an estimator given a bound over-trusts nothing.
* the accelerometer the same way, on the acceleration record in m/s^2 (no unit change).

One value per key for all axes: the largest of the analysed axes (conservative; the
comments list every axis).  allan_variance_ros and imu_utils average the axes instead.
Bias instability B has no key in Kalibr's model and appears only as a comment.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from gyrod.analysis.allan import NoiseFit
from gyrod.samples import RAD_PER_DEG


@dataclass(frozen=True, slots=True)
class KalibrValue:
    """One Kalibr figure: ``value`` in ``unit``; ``bound`` True when some axis gave only an
    upper bound; ``per_axis`` the figure of each axis; ``note`` the comment to write."""

    key: str
    value: float
    unit: str
    bound: bool
    per_axis: dict[str, float]
    note: str


def _term(fits: Mapping[str, NoiseFit], symbol: str, to_si: float, key: str, unit: str) -> KalibrValue:
    per: dict[str, float] = {}
    bounded: list[str] = []
    for axis, fit in fits.items():
        t = fit.term(symbol)
        if t.constrained:
            per[axis] = t.value * to_si
        else:
            per[axis] = t.upper_bound * to_si
            bounded.append(axis)
    worst = max(per, key=lambda a: per[a])
    each = ", ".join(f"{a} {v:.4g}{' (bound)' if a in bounded else ''}" for a, v in per.items())
    taus = {f"{f.tau_min_s:.3g}-{f.tau_max_s:.3g} s" for f in fits.values()}
    if worst in bounded:
        note = (f"{unit}; UPPER BOUND: the record (fit over tau {', '.join(sorted(taus))}) does not "
                f"constrain {symbol}; axes: {each}")
    else:
        note = f"{unit}; {symbol} fitted over tau {', '.join(sorted(taus))}, largest axis {worst}; axes: {each}"
    return KalibrValue(key, per[worst], unit, worst in bounded, per, note)


def gyro_values(fits: Mapping[str, NoiseFit]) -> tuple[KalibrValue, KalibrValue]:
    """(gyroscope_noise_density, gyroscope_random_walk) from gyro fits in deg/s units."""
    if not fits:
        raise ValueError("no gyro axis to take Kalibr's figures from")
    return (_term(fits, "N", RAD_PER_DEG, "gyroscope_noise_density", "rad/s/sqrt(Hz)"),
            _term(fits, "K", RAD_PER_DEG, "gyroscope_random_walk", "rad/s^2/sqrt(Hz)"))


def accel_values(fits: Mapping[str, NoiseFit]) -> tuple[KalibrValue, KalibrValue]:
    """(accelerometer_noise_density, accelerometer_random_walk) from fits of an
    acceleration record in m/s^2."""
    if not fits:
        raise ValueError("no accelerometer axis to take Kalibr's figures from")
    return (_term(fits, "N", 1.0, "accelerometer_noise_density", "m/s^2/sqrt(Hz)"),
            _term(fits, "K", 1.0, "accelerometer_random_walk", "m/s^3/sqrt(Hz)"))


def kalibr_yaml(gyro: Mapping[str, NoiseFit], update_rate_hz: float, *, source: str, stream: str,
                rostopic: str = "/imu0", accel: Mapping[str, NoiseFit] | None = None,
                accel_note: str = "") -> str:
    """The text of a Kalibr ``imu.yaml`` (see the module docstring).  ``accel`` None: the
    accelerometer keys are left out, with ``accel_note`` saying why."""
    g_n, g_k = gyro_values(gyro)
    lines = [
        "# Kalibr IMU noise model (imu.yaml), written by gyrod analyze",
        f"# log: {source} ({stream}); gyro axes {', '.join(gyro)}",
        "# Continuous-time figures from the overlapping Allan deviation (IEEE Std 952 five-term fit):",
        "#   *_noise_density = N, the random walk of angle / velocity: ADEV(tau) = N / sqrt(tau)",
        "#   *_random_walk   = K, the rate random walk of the bias:   ADEV(tau) = K * sqrt(tau / 3)",
        "#   gyro: gyrod fits N in deg/s/sqrt(Hz) and K in deg/s^2/sqrt(Hz); x pi/180 gives rad/s units",
        "#   (N in deg/sqrt(h): / 60 * pi/180).  Accelerometer: fitted in m/s^2 units, no conversion.",
        "# Each key is the largest of the analysed axes.  Kalibr's advice: inflate these for a moving,",
        "# vibrating vehicle (a static bench record gives the floor).",
    ]
    b = {a: f.term("B") for a, f in gyro.items()}
    lines.append("# gyro bias instability B (no Kalibr key): " + ", ".join(
        f"{a} {t.value * RAD_PER_DEG:.3g} rad/s" + ("" if t.constrained else " (not constrained)")
        for a, t in b.items()))
    lines.append("")
    if accel:
        a_n, a_k = accel_values(accel)
        for v in (a_n, a_k):
            lines.append(f"{v.key}: {v.value:.6e}  # {v.note}")
    else:
        lines.append("# accelerometer_noise_density, accelerometer_random_walk: left out: "
                     + (accel_note or "the log has no accelerometer"))
    for v in (g_n, g_k):
        lines.append(f"{v.key}: {v.value:.6e}  # {v.note}")
    topic = rostopic.replace('"', '\\"')
    lines.append(f'rostopic: "{topic}"  # the IMU topic (gyrod analyze --rostopic)')
    lines.append(f"update_rate: {update_rate_hz:.6g}  # Hz, the log's median sample rate")
    return "\n".join(lines) + "\n"
