"""Compensation methods by name, all behind the :class:`~gyrod.estimators.filtering.AxisMethod` contract.

=========  ====================================================================
name       what it is
=========  ====================================================================
none       start-up bias removal only: output = z - mean(still window)
ar-skf     one AR(2) on the raw (mean-removed) signal + plain Kalman filter
ms-skf     multiscale (bior1.5, depth 4) AR(2) per band, joint KF, alpha = 1
ms-fakf    the paper's full method: ms-skf + the fuzzy-adaptive R (Table 2)
ms-rate    gyrod's default: rate in the state, gain 1 (``gyrod.estimators.ratekf``)
=========  ====================================================================

The three paper methods share one implementation, :class:`~gyrod.estimators.paper.KalmanMethod`,
over the compiled loop in :mod:`gyrod.estimators.kalman`; they differ only in the model (one band or
five) and the alpha mode.

Importing this module costs numpy only: a method's module (and its compiled kernels, pywt, numba)
is imported when that method is first built, so a daemon loads only the method it runs
(``tests/test_layout.py`` checks the daemon's import closure).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from gyrod.estimators.filtering import AxisOutput, BoolArray, FloatArray
from gyrod.estimators.names import DEFAULT_METHOD, PAPER_METHODS


class BiasRemoval:
    """``none``: subtract the still window's mean; nothing else (the daemon's pass-through)."""

    has_rest_decision = False
    tracks_vibration = False

    def __init__(self, still_window_rad_s: FloatArray) -> None:
        self.name = "none"
        self.bias = float(np.mean(still_window_rad_s))

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> BiasRemoval:
        """Rebuilt from :meth:`get_state` output (a saved state)."""
        m = cls.__new__(cls)
        m.name = "none"
        m.set_state(state)
        return m

    def process(self, z_rad_s: FloatArray, usable: BoolArray) -> AxisOutput:
        z = np.asarray(z_rad_s, np.float64)
        n = z.shape[0]
        nan = np.full(n, np.nan)
        rate = np.where(usable, z - self.bias, np.nan)
        return AxisOutput(rate, np.full(n, self.bias), np.ones(n), nan, nan, np.zeros(n, np.bool_))

    def skip(self, n_missing: int) -> None:
        return None

    def restart(self) -> None:
        """Nothing dynamic to forget: the output is z - bias."""
        return None

    def fit(self, still_window_rad_s: FloatArray) -> float:
        return self.bias  # start-up bias only, by definition

    def swap(self, model: float) -> None:
        return None

    @property
    def bias_rad_s(self) -> float:
        """The bias removed, rad/s."""
        return self.bias

    def rebias(self, bias_rad_s: float) -> float:
        """A verified still stretch's mean is the start-up bias now (it replaces the model)."""
        change, self.bias = float(bias_rad_s) - self.bias, float(bias_rad_s)
        return change

    def refit(self, still_window_rad_s: FloatArray) -> None:
        return None

    def get_state(self) -> dict[str, Any]:
        return {"name": self.name, "bias": self.bias}

    def set_state(self, state: dict[str, Any]) -> None:
        bias = float(state["bias"])
        if not np.isfinite(bias):
            raise ValueError("the bias must be finite")
        self.bias = bias


def _rate_factory() -> Callable[..., Any]:
    from gyrod.estimators.ratekf import make_rate_filter  # noqa: PLC0415 (numba: only for ms-rate)

    return make_rate_filter


def _rate_from_state(state: dict[str, Any]) -> Any:
    """``ms-rate`` rebuilt from a saved axis state, without identifying anything."""
    from gyrod.estimators.ratekf import RateFilter  # noqa: PLC0415 (numba: only for ms-rate)

    return RateFilter.from_state(state)


def method_names() -> tuple[str, ...]:
    return ("none", *PAPER_METHODS, DEFAULT_METHOD)


def make_method(name: str, still_window_rad_s: FloatArray, rate_hz: float, **settings: Any) -> Any:
    """Build one axis of method ``name`` from a still window (rad/s) at ``rate_hz``.

    ``settings`` go to the method's settings dataclass (for the paper methods:
    ``fuzzy_window``, ``alpha_mode``, ``r_scale``).  Raises ValueError for an unknown
    name, listing the known ones.
    """
    w = np.asarray(still_window_rad_s, np.float64)
    if name == "none":
        return BiasRemoval(w)
    if name in PAPER_METHODS:
        from gyrod.estimators.paper import KalmanSettings, make_paper_method  # noqa: PLC0415 (numba, pywt)

        return make_paper_method(name, w, rate_hz, KalmanSettings(**settings))
    if name == DEFAULT_METHOD:
        return _rate_factory()(w, rate_hz, **settings)
    raise ValueError(f"unknown method {name!r}; known: {', '.join(method_names())}")


def method_from_state(name: str, state: dict[str, Any]) -> Any:
    """One axis of method ``name`` rebuilt from its ``get_state()`` output (a saved state),
    without identifying a model (except ``ms-rate``, see :func:`_rate_from_state`).
    ValueError, KeyError or TypeError for a state that is not one of ``name``'s."""
    if not isinstance(state, dict):
        raise ValueError("an axis state must be an object")
    if state.get("name") != name:
        raise ValueError(f"state of {state.get('name')!r} cannot load into {name!r}")
    if name == "none":
        return BiasRemoval.from_state(state)
    if name in PAPER_METHODS:
        from gyrod.estimators.paper import KalmanMethod  # noqa: PLC0415 (numba, pywt)

        return KalmanMethod.from_state(state)
    if name == DEFAULT_METHOD:
        return _rate_from_state(state)
    raise ValueError(f"unknown method {name!r}; known: {', '.join(method_names())}")


def prepare(name: str, **settings: Any) -> None:
    """Compile (or load from cache) the kernels of method ``name`` now, on a synthetic
    window, so the first real identification does not stall the input for seconds."""
    rng = np.random.default_rng(0)
    window = rng.normal(0.0, 1e-3, 256)
    m = make_method(name, window, 100.0, **settings)
    m.process(window[:16], np.ones(16, np.bool_))
    m.skip(2)
    m.swap(m.fit(window))

