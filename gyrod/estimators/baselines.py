"""Reference compensation methods: start-up bias removal, PT1 and 2nd-order Butterworth low-pass.

These are the baselines the ``evaluate`` harness scores gyrod's methods against.  Each is an
:class:`~gyrod.estimators.filtering.AxisMethod`:

* ``bias``            output = z - b0, with b0 the mean of the still start-up window (rad/s);
* ``pt1-<fc>``        bias removal, then a first-order low-pass (PT1) of corner ``fc`` Hz,
                      y(k) = y(k-1) + a (x(k) - y(k-1)), a = 1 - exp(-2 pi fc / fs);
* ``bw2-<fc>``        bias removal, then a 2nd-order Butterworth low-pass of corner ``fc`` Hz
                      (``scipy.signal.butter``), what PX4 runs on board.

All are causal and block-split invariant: the IIR state (direct form II transposed) is carried
in plain arrays.  An unusable sample (``usable`` False) does not enter the filter: the last
output is fed back as the input (the filter coasts), and that held value is the output.
``refit`` measures a new start-up bias and slews to it over ``refit_ramp_s`` seconds, so the
output does not jump.  ``restart`` (after a long gap or a load from a saved state) forgets the
filter memory and starts the filter at steady state on the next usable sample's bias-removed
value (``scipy.signal.lfilter_zi``), so a restart in motion passes the rate at once instead of
ramping up from 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from scipy import signal

from gyrod.estimators.filtering import AxisOutput, BoolArray, FloatArray


@numba.njit(cache=True)
def _iir_block(
    z: FloatArray,
    usable: BoolArray,
    b: FloatArray,
    a: FloatArray,
    zi: FloatArray,
    bias: FloatArray,
    out: FloatArray,
    out_bias: FloatArray,
) -> None:
    """Run the IIR ``b/a`` (a[0] == 1) over ``z - bias`` in place.

    ``zi`` (order) is the transposed-direct-form state; ``bias`` holds
    [bias, pending slew per sample, samples of slew left, last output].
    """
    order = zi.shape[0]
    for k in range(z.shape[0]):
        if bias[2] > 0.0:
            bias[0] += bias[1]
            bias[2] -= 1.0
        if usable[k]:
            x = z[k] - bias[0]
        else:
            x = bias[3]
        y = b[0] * x + (zi[0] if order > 0 else 0.0)
        for i in range(order - 1):
            zi[i] = b[i + 1] * x + zi[i + 1] - a[i + 1] * y
        if order > 0:
            zi[order - 1] = b[order] * x - a[order] * y
        bias[3] = y
        out[k] = y
        out_bias[k] = bias[0]


@dataclass(frozen=True, slots=True)
class LowPassSettings:
    """Settings of a baseline.

    ``kind``          'bias' (none), 'pt1' or 'bw2';
    ``corner_hz``     the low-pass corner (Hz; ignored for 'bias');
    ``refit_ramp_s``  seconds over which a refit's bias change is slewed in (default 1 s).
    """

    kind: str = "bias"
    corner_hz: float = 5.0
    refit_ramp_s: float = 1.0


class LowPassMethod:
    """Start-up bias removal, optionally followed by a PT1 or Butterworth low-pass."""

    has_rest_decision = False
    tracks_vibration = False

    def __init__(self, still_window_rad_s: FloatArray, rate_hz: float, settings: LowPassSettings) -> None:
        w = np.asarray(still_window_rad_s, dtype=np.float64)
        w = w[np.isfinite(w)]
        if w.size == 0:
            raise ValueError("the still window holds no finite sample")
        self._design(rate_hz, settings)
        # bias, slew per sample, slew samples left, last output
        self._bias = np.array([float(np.mean(w)), 0.0, 0.0, 0.0])

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> LowPassMethod:
        """Rebuilt from :meth:`get_state` output (a saved state): the filter is designed
        from the saved rate and settings, nothing is measured."""
        m = cls.__new__(cls)
        m._design(float(state["rate_hz"]), LowPassSettings(**state["settings"]))
        m.set_state(state)
        return m

    def _design(self, rate_hz: float, settings: LowPassSettings) -> None:
        """The filter coefficients and an empty filter memory for ``settings`` at ``rate_hz``."""
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        self.settings = settings
        self.rate_hz = float(rate_hz)
        if settings.kind == "bias":
            self.name = "bias"
            self._b = np.array([1.0])
            self._a = np.array([1.0])
        elif settings.kind == "pt1":
            self.name = f"pt1-{settings.corner_hz:g}"
            if not 0 < settings.corner_hz < rate_hz / 2:
                raise ValueError(f"PT1 corner {settings.corner_hz:g} Hz must lie in (0, {rate_hz / 2:g}) Hz, "
                                 f"below the Nyquist rate of {rate_hz:g} Hz")
            alpha = 1.0 - np.exp(-2.0 * np.pi * settings.corner_hz / rate_hz)
            self._b = np.array([alpha, 0.0])
            self._a = np.array([1.0, -(1.0 - alpha)])
        elif settings.kind == "bw2":
            self.name = f"bw2-{settings.corner_hz:g}"
            if not 0 < settings.corner_hz < rate_hz / 2:
                raise ValueError(f"Butterworth corner {settings.corner_hz:g} Hz must lie in (0, {rate_hz / 2:g}) Hz, "
                                 f"below the Nyquist rate of {rate_hz:g} Hz")
            bb, aa = signal.butter(2, settings.corner_hz, fs=rate_hz)
            self._b = np.asarray(bb, np.float64)
            self._a = np.asarray(aa, np.float64)
        else:
            raise ValueError(f"unknown baseline kind {settings.kind!r}")
        self._zi = np.zeros(self._b.shape[0] - 1)
        #: the state of a unit step at steady state (``restart`` scales it by the first input)
        self._zi_unit = np.asarray(signal.lfilter_zi(self._b, self._a), np.float64) if self._zi.size else self._zi
        self._restart_pending = False

    def process(self, z_rad_s: FloatArray, usable: BoolArray) -> AxisOutput:
        z = np.ascontiguousarray(z_rad_s, dtype=np.float64)
        u = np.ascontiguousarray(usable, dtype=np.bool_) & np.isfinite(z)
        n = z.shape[0]
        out = np.empty(n)
        ob = np.empty(n)
        k0 = 0
        if self._restart_pending and u.any():
            k0 = int(np.flatnonzero(u)[0])
            if k0:  # unusable samples before the first usable one coast on the held output
                _iir_block(z[:k0], u[:k0], self._b, self._a, self._zi, self._bias, out[:k0], ob[:k0])
            x0 = z[k0] - self._bias[0]
            self._zi = self._zi_unit * x0
            self._bias[3] = x0
            self._restart_pending = False
        _iir_block(z[k0:], u[k0:], self._b, self._a, self._zi, self._bias, out[k0:], ob[k0:])
        return AxisOutput(out, ob, np.ones(n), np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, np.bool_))

    def restart(self) -> None:
        """Forget the filter memory; keep the bias (a pending slew completes at once).  The
        filter restarts at steady state on the next usable sample."""
        if self._bias[2] > 0:
            self._bias[0] += self._bias[1] * self._bias[2]
            self._bias[1] = self._bias[2] = 0.0
        self._zi = np.zeros_like(self._zi)
        self._bias[3] = 0.0
        self._restart_pending = True

    def skip(self, n_missing: int) -> None:
        if n_missing <= 0:
            return
        n = int(min(n_missing, 100_000))
        self.process(np.zeros(n), np.zeros(n, np.bool_))

    def fit(self, still_window_rad_s: FloatArray) -> float:
        """The new start-up bias (rad/s): the mean of the finite samples of the window."""
        w = np.asarray(still_window_rad_s, dtype=np.float64)
        w = w[np.isfinite(w)]
        if w.size == 0:
            raise ValueError("the still window holds no finite sample")
        return float(np.mean(w))

    def swap(self, model: Any) -> None:
        """Slew the removed bias to ``model`` over ``refit_ramp_s`` (no output jump)."""
        n = max(1.0, round(self.settings.refit_ramp_s * self.rate_hz))
        self._bias[1] = (float(model) - self._bias[0]) / n
        self._bias[2] = n

    def refit(self, still_window_rad_s: FloatArray) -> None:
        """``swap(fit(window))``."""
        self.swap(self.fit(still_window_rad_s))

    def rebias(self, bias_rad_s: float) -> float:
        """Slew to a verified still stretch's mean, as :meth:`swap` does; returns the change."""
        change = float(bias_rad_s) - float(self._bias[0])
        self.swap(float(bias_rad_s))
        return change

    def get_state(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "rate_hz": self.rate_hz,
            "settings": {"kind": self.settings.kind, "corner_hz": self.settings.corner_hz,
                         "refit_ramp_s": self.settings.refit_ramp_s},
            "zi": self._zi.tolist(),
            "bias": self._bias.tolist(),
            "restart_pending": self._restart_pending,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        if state.get("name") != self.name:
            raise ValueError(f"state of {state.get('name')!r} cannot load into {self.name!r}")
        zi = np.array(state["zi"], dtype=np.float64)
        bias = np.array(state["bias"], dtype=np.float64)
        if zi.shape != self._zi.shape or bias.shape != (4,):  # the compiled loop indexes them unchecked
            raise ValueError("state arrays have the wrong length")
        self._zi, self._bias = zi, bias
        self._restart_pending = bool(state.get("restart_pending", False))


def make_bias_removal(still_window_rad_s: FloatArray, rate_hz: float, **settings: Any) -> LowPassMethod:
    """Start-up bias removal only."""
    return LowPassMethod(still_window_rad_s, rate_hz, LowPassSettings(kind="bias", **settings))


def make_pt1(still_window_rad_s: FloatArray, rate_hz: float, corner_hz: float = 5.0,
             **settings: Any) -> LowPassMethod:
    """Start-up bias removal + first-order low-pass at ``corner_hz``."""
    return LowPassMethod(still_window_rad_s, rate_hz,
                         LowPassSettings(kind="pt1", corner_hz=corner_hz, **settings))


def make_butterworth(still_window_rad_s: FloatArray, rate_hz: float, corner_hz: float = 20.0,
                     **settings: Any) -> LowPassMethod:
    """Start-up bias removal + 2nd-order Butterworth low-pass at ``corner_hz``."""
    return LowPassMethod(still_window_rad_s, rate_hz,
                         LowPassSettings(kind="bw2", corner_hz=corner_hz, **settings))
