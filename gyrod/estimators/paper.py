"""The paper's three methods (``ar-skf``, ``ms-skf``, ``ms-fakf``): :class:`KalmanMethod` over the
compiled loop in :mod:`gyrod.estimators.kalman`, identified by :mod:`gyrod.estimators.identify`.

Kept out of :mod:`gyrod.estimators.methods` so that a daemon running another method (the default
``ms-rate``) never imports this module's kernels: :func:`gyrod.estimators.methods.make_method`
imports it when a paper method is asked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gyrod.estimators.filtering import AxisOutput, BoolArray, FloatArray
from gyrod.estimators.identify import MultiscaleModel, identify, identify_single, stationary_p
from gyrod.estimators.kalman import AlphaMode, predict_n, run_block
from gyrod.estimators.names import PAPER_METHODS

#: longest gap propagated sample by sample; beyond it the state relaxes to the prior
MAX_GAP_PREDICT = 10_000


@dataclass(frozen=True, slots=True)
class KalmanSettings:
    """Settings of the paper's filters.

    ``fuzzy_window``: innovations in the fuzzy controller's window (samples).
    ``alpha_mode``: NOMINAL (R_k = alpha_k R0, default) or CUMULATIVE.
    ``r_scale``: R = r_scale x the still window's variance.
    """

    fuzzy_window: int = 100
    alpha_mode: AlphaMode = AlphaMode.NOMINAL
    r_scale: float = 1.0


class KalmanMethod:
    """The paper's joint multiscale Kalman filter on one axis (see :mod:`gyrod.estimators.kalman`).

    The whole state lives in plain numpy arrays: ``x`` (2 nb), ``p`` (2 nb x 2 nb), the
    innovation window ``win_y`` / ``win_s`` (fixed size W), ``ist`` (ring position, fill
    count, R-clamp hits) and ``fst`` (current R, running window sums).
    """

    has_rest_decision = False
    tracks_vibration = False

    def __init__(self, name: str, model: MultiscaleModel, mode: AlphaMode, window: int,
                 r_scale: float = 1.0) -> None:
        if window < 2:
            raise ValueError("fuzzy window must hold at least 2 innovations")
        self.name = name
        self.mode = mode
        self.r_scale = r_scale
        self._set_model(model)
        self.x = np.zeros(2 * len(model.bands))
        self.p = stationary_p(model)
        self.win_y = np.zeros(window)
        self.win_s = np.zeros(window)
        self.ist = np.zeros(3, np.int64)
        self.fst = np.zeros(4)
        self.fst[0] = model.R

    def _set_model(self, model: MultiscaleModel) -> None:
        self.model = model
        self.a1 = np.array([b.a1 for b in model.bands])
        self.a2 = np.array([b.a2 for b in model.bands])
        self.q = np.array([b.q for b in model.bands])

    @property
    def clamp_hits(self) -> int:
        """Samples at which cumulative R hit its clamp (CUMULATIVE mode only)."""
        return int(self.ist[2])

    @property
    def r_current(self) -> float:
        """R in force at the last sample, (rad/s)^2."""
        return float(self.fst[0]) if self.mode == AlphaMode.CUMULATIVE else self.model.R

    def process(self, z_rad_s: FloatArray, usable: BoolArray) -> AxisOutput:
        z = np.ascontiguousarray(z_rad_s, dtype=np.float64) - self.model.mean
        ok = np.ascontiguousarray(usable, dtype=np.bool_) & np.isfinite(z)
        n = z.shape[0]
        rate, alpha, innov, s = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        run_block(z, ok, self.a1, self.a2, self.q, self.model.R, int(self.mode), self.x, self.p,
                  self.win_y, self.win_s, self.ist, self.fst, rate, alpha, innov, s)
        return AxisOutput(rate, np.full(n, self.model.mean), alpha, innov, s, np.zeros(n, np.bool_))

    def skip(self, n_missing: int) -> None:
        if n_missing <= 0:
            return
        if n_missing > MAX_GAP_PREDICT:
            self.x[:] = 0.0
            self.p[:] = stationary_p(self.model)
            return
        predict_n(self.x, self.p, self.a1, self.a2, self.q, n_missing)

    def restart(self) -> None:
        """Forget the dynamic state: X = 0, P = the model's stationary covariance, an empty
        innovation window (alpha = 1 until it fills again), R back to R0; the model (and
        its mean, the bias) stays."""
        self.x[:] = 0.0
        self.p = stationary_p(self.model)
        self.win_y[:] = 0.0
        self.win_s[:] = 0.0
        self.ist[0] = self.ist[1] = 0
        self.fst[:] = 0.0
        self.fst[0] = self.model.R

    def fit(self, still_window_rad_s: FloatArray) -> MultiscaleModel:
        """Identify a model from a still window; touches no state (safe on a worker thread)."""
        single = len(self.model.bands) == 1
        ident = identify_single if single else identify
        return ident(still_window_rad_s, self.model.rate_hz, r_scale=self.r_scale)

    def swap(self, model: MultiscaleModel) -> None:
        """Put a model from :meth:`fit` in force.  X and P carry over, so the output H X
        does not jump; the new bias enters through the innovations and the output
        converges to it at the filter's own pace."""
        if len(model.bands) != len(self.model.bands):
            raise ValueError("a swapped-in model must have the same bands")
        self._set_model(model)

    def refit(self, still_window_rad_s: FloatArray) -> None:
        self.swap(self.fit(still_window_rad_s))

    @property
    def bias_rad_s(self) -> float:
        """The bias removed (the model's mean), rad/s."""
        return float(self.model.mean)

    def rebias(self, bias_rad_s: float) -> float:
        """The bias is the model's mean: a verified still stretch's model (:meth:`swap`) set it
        already (the window mean); nothing more to do.  Returns 0."""
        del bias_rad_s
        return 0.0

    def get_state(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "mode": int(self.mode),
            "r_scale": self.r_scale,
            "model": self.model.to_json(),
            "x": self.x.tolist(),
            "p": self.p.tolist(),
            "win_y": self.win_y.tolist(),
            "win_s": self.win_s.tolist(),
            "ist": self.ist.tolist(),
            "fst": self.fst.tolist(),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> KalmanMethod:
        """A filter rebuilt from :meth:`get_state` output (a saved state), without
        identifying anything; errors as :meth:`set_state`."""
        m = cls.__new__(cls)
        m.set_state(state)  # sets every attribute __init__ sets
        return m

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state` output.  Every array is checked against the model's
        shape first (the compiled filter indexes them unchecked): ValueError, KeyError or
        TypeError for a state that does not fit, and then nothing is changed."""
        name = str(state["name"])
        if name not in PAPER_METHODS:
            raise ValueError(f"state of {name!r} is not one of the paper's methods")
        mode = AlphaMode(state["mode"])
        r_scale = float(state["r_scale"])
        model = MultiscaleModel.from_json(state["model"])
        nx = 2 * len(model.bands)
        arrays = {k: np.array(state[k], np.float64) for k in ("x", "p", "win_y", "win_s", "fst")}
        ist = np.array(state["ist"], np.int64)
        w = arrays["win_y"].shape[0] if arrays["win_y"].ndim == 1 else 0
        shapes = {"x": (nx,), "p": (nx, nx), "win_y": (w,), "win_s": (w,), "fst": (4,)}
        for k, shape in shapes.items():
            if arrays[k].shape != shape or not np.isfinite(arrays[k]).all():
                raise ValueError(f"{k} must be {shape} finite values for {len(model.bands)} bands")
        if nx == 0 or w < 2 or ist.shape != (3,) or not (0 <= ist[0] < w and 0 <= ist[1] <= w):
            raise ValueError("the innovation window or its position is malformed")
        self.name, self.mode, self.r_scale = name, mode, r_scale
        self._set_model(model)
        self.x, self.p, self.win_y, self.win_s, self.fst = (arrays[k] for k in ("x", "p", "win_y", "win_s", "fst"))
        self.ist = ist


def make_paper_method(name: str, still_window_rad_s: FloatArray, rate_hz: float,
                      settings: KalmanSettings | None = None) -> KalmanMethod:
    """Build ``ar-skf``, ``ms-skf`` or ``ms-fakf`` from a still window (rad/s)."""
    s = settings or KalmanSettings()
    if name == "ar-skf":
        return KalmanMethod(name, identify_single(still_window_rad_s, rate_hz, r_scale=s.r_scale),
                            AlphaMode.FIXED, s.fuzzy_window, s.r_scale)
    if name not in ("ms-skf", "ms-fakf"):
        raise ValueError(f"unknown paper method {name!r}")
    model = identify(still_window_rad_s, rate_hz, r_scale=s.r_scale)
    mode = AlphaMode.FIXED if name == "ms-skf" else s.alpha_mode
    return KalmanMethod(name, model, mode, s.fuzzy_window, s.r_scale)
