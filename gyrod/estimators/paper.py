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

    def set_state(self, state: dict[str, Any]) -> None:
        self.name = state["name"]
        self.mode = AlphaMode(state["mode"])
        self.r_scale = float(state["r_scale"])
        self._set_model(MultiscaleModel.from_json(state["model"]))
        self.x = np.array(state["x"], np.float64)
        self.p = np.array(state["p"], np.float64)
        self.win_y = np.array(state["win_y"], np.float64)
        self.win_s = np.array(state["win_s"], np.float64)
        self.ist = np.array(state["ist"], np.int64)
        self.fst = np.array(state["fst"], np.float64)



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
