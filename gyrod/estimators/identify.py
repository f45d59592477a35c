"""Drift-model identification from a still window (paper sections 1-2).

Steps, on one axis of a still window S (rad/s):

1. Remove the mean: ``mean`` is the deterministic bias, reported and subtracted.
2. Decompose with ``bior1.5`` to depth J = 4 (Mallat algorithm, ``pywt.wavedec``) and
   reconstruct each scale on its own by ``pywt.waverec`` with every other band zeroed, so
   that S - mean = A4 + D4 + D3 + D2 + D1 exactly (to rounding, ~1e-16; eq. 1).
   ``pywt.upcoef`` is *not* used: it misaligns the A4/D4 bands.
3. Fit AR(2) to each reconstructed scale, x(k+1) = a1 x(k) + a2 x(k-1) + e(k), by the
   2x2 least-squares normal equations; the residual variance is that scale's process noise
   Q_i, and a Ljung-Box statistic on the residual says how white it is.
4. R, the measurement-noise variance of eq. 3, is ``r_scale`` x the variance of the
   mean-removed window (default 1.0: the paper's AR + SKF figure is reproduced with R
   near the raw variance; measured in ``docs/paper-reproduction.md``).

A fitted AR(2) that is not stationary (a root on or outside the unit circle, which the
Haar-staircase A4 band can produce) is pulled inside by scaling its roots to
``MAX_ROOT`` and flagged ``stabilised``; the stationary covariance then exists and is the
initial P (the discrete Lyapunov solution of each companion block, see :func:`stationary_p`).

A model is plain data and round-trips through JSON (:meth:`MultiscaleModel.to_json`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np
import numpy.typing as npt

from gyrod.estimators.numerics import chi2_sf

WAVELET = "bior1.5"
DEPTH = 4
BAND_NAMES = ("D1", "D2", "D3", "D4", "A4")  # state order: D1 first, as the paper's X
MAX_ROOT = 0.999
LJUNG_BOX_LAGS = 20
#: fewest samples a window needs for the depth-4 decomposition and five AR(2) fits
MIN_WINDOW = 64


@dataclass(frozen=True, slots=True)
class BandModel:
    """AR(2) model of one reconstructed scale: x(k+1) = a1 x(k) + a2 x(k-1) + e(k).

    ``q``: residual variance Var(e), (rad/s)^2.  ``variance``: the band's own variance,
    (rad/s)^2 (the paper's Table 1).  ``ljung_box_q`` / ``ljung_box_p``: whiteness of the
    residual over ``LJUNG_BOX_LAGS`` lags (p > 0.05: no evidence against whiteness).
    ``stabilised``: the fitted roots were pulled inside the unit circle.
    """

    name: str
    a1: float
    a2: float
    q: float
    variance: float
    ljung_box_q: float
    ljung_box_p: float
    stabilised: bool = False


@dataclass(frozen=True, slots=True)
class MultiscaleModel:
    """A drift model of one axis: the bias removed, R, and one AR(2) per band.

    ``bands`` are in state order (D1 .. D4, A4 for the multiscale model; a single band
    named ``raw`` for the plain AR(2) model of ``ar-skf``).  ``sum_error`` is the max
    abs difference between the window and mean + sum of the bands, rad/s.
    """

    rate_hz: float
    samples: int
    mean: float
    raw_variance: float
    R: float
    bands: tuple[BandModel, ...]
    sum_error: float = 0.0
    wavelet: str = WAVELET
    depth: int = DEPTH
    extra: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @staticmethod
    def from_dict(d: dict[str, object]) -> MultiscaleModel:
        bands = tuple(BandModel(**b) for b in d["bands"])  # type: ignore[attr-defined]
        rest = {k: v for k, v in d.items() if k != "bands"}
        return MultiscaleModel(bands=bands, **rest)  # type: ignore[arg-type]

    @staticmethod
    def from_json(text: str) -> MultiscaleModel:
        return MultiscaleModel.from_dict(json.loads(text))


def decompose(signal: npt.ArrayLike, wavelet: str = WAVELET, depth: int = DEPTH) -> dict[str, npt.NDArray[np.float64]]:
    """Per-scale reconstructions of ``signal``: {'A4', 'D4', 'D3', 'D2', 'D1'} (for depth 4),
    each the length of the input, summing back to it (eq. 1).

    Equivalent to ``pywt.waverec`` of the coefficients with every other band zeroed, but a
    band starts its inverse transform at its own level (the levels above it are all zero),
    so D1 costs one inverse step instead of four.  pywt is imported here, by the
    identification that needs it, not with the module (a daemon running ``ms-rate`` never
    loads it)."""
    import pywt  # noqa: PLC0415

    x = np.asarray(signal, dtype=np.float64)
    n = x.shape[0]
    coeffs = pywt.wavedec(x, wavelet, level=depth)
    details = coeffs[1:]  # cD_depth .. cD_1
    out: dict[str, npt.NDArray[np.float64]] = {}
    for i in range(depth + 1):  # 0: the approximation, i >= 1: cD at level depth + 1 - i
        rec = coeffs[0] if i == 0 else pywt.idwt(None, details[i - 1], wavelet)
        for d in details[max(i, 1) if i else 0:]:
            if rec.shape[0] == d.shape[0] + 1:  # pywt.waverec's length rule
                rec = rec[:-1]
            rec = pywt.idwt(rec, None, wavelet)
        out[f"A{depth}" if i == 0 else f"D{depth + 1 - i}"] = np.asarray(rec[:n])
    return out


def fit_ar2(x: npt.NDArray[np.float64]) -> tuple[float, float, float, npt.NDArray[np.float64]]:
    """Least-squares AR(2) fit of a zero-mean series: returns (a1, a2, q, residual)."""
    y, x1, x2 = x[2:], x[1:-1], x[:-2]
    s11, s12, s22 = float(x1 @ x1), float(x1 @ x2), float(x2 @ x2)
    b1, b2 = float(x1 @ y), float(x2 @ y)
    det = s11 * s22 - s12 * s12
    if det <= 1e-300 * max(s11 * s22, 1e-300):
        a1 = b1 / s11 if s11 > 0 else 0.0
        a2 = 0.0
    else:
        a1 = (b1 * s22 - b2 * s12) / det
        a2 = (b2 * s11 - b1 * s12) / det
    e = y - a1 * x1 - a2 * x2
    return float(a1), float(a2), float(e @ e / max(e.shape[0], 1)), e


def stabilise(a1: float, a2: float) -> tuple[float, float, bool]:
    """Pull AR(2) roots inside |z| <= MAX_ROOT.  Returns (a1, a2, changed)."""
    disc = a1 * a1 + 4.0 * a2  # roots of z^2 - a1 z - a2: (a1 +- sqrt(disc)) / 2
    largest = (abs(a1) + math.sqrt(disc)) / 2.0 if disc >= 0 else math.sqrt(-a2)
    if largest < MAX_ROOT:
        return a1, a2, False
    roots = np.roots([1.0, -a1, -a2])
    r = np.abs(roots)
    roots = np.where(r > MAX_ROOT, roots * (MAX_ROOT / np.maximum(r, 1e-300)), roots)
    poly = np.real(np.poly(roots))
    return float(-poly[1]), float(-poly[2]), True


def ljung_box(e: npt.NDArray[np.float64], lags: int = LJUNG_BOX_LAGS, fitted: int = 2) -> tuple[float, float]:
    """Ljung-Box Q statistic and its chi-square p-value (``lags - fitted`` dof)."""
    n = e.shape[0]
    lags = min(lags, max(n // 5, fitted + 1))
    d = e - e.mean()
    c0 = d @ d
    if c0 <= 0:
        return 0.0, 1.0
    k = np.arange(1, lags + 1)
    rho = np.array([d[j:] @ d[:-j] for j in k]) / c0  # BLAS dot products
    q = float(n * (n + 2) * np.sum(rho**2 / (n - k)))
    return q, chi2_sf(max(lags - fitted, 1), q)  # chi-square survival function


def _band(name: str, x: npt.NDArray[np.float64]) -> BandModel:
    a1, a2, q, e = fit_ar2(x)
    a1s, a2s, changed = stabilise(a1, a2)
    if changed:
        e = x[2:] - a1s * x[1:-1] - a2s * x[:-2]
        q = float(e @ e / e.shape[0])
    lbq, lbp = ljung_box(e)
    mean = float(x.mean())
    return BandModel(name, a1s, a2s, max(q, 1e-30), float(x @ x) / x.shape[0] - mean * mean, lbq, lbp, changed)


def _check_window(window: npt.ArrayLike) -> npt.NDArray[np.float64]:
    w = np.asarray(window, dtype=np.float64)
    if w.ndim != 1:
        raise ValueError("identification window must be one axis (1-D)")
    if w.shape[0] < MIN_WINDOW:
        raise ValueError(f"identification needs at least {MIN_WINDOW} samples, got {w.shape[0]}")
    if not np.isfinite(w).all():
        raise ValueError("identification window holds NaN or inf")
    return w


def identify(window: npt.ArrayLike, rate_hz: float, *, r_scale: float = 1.0) -> MultiscaleModel:
    """The paper's multiscale model of a still window (rad/s) sampled at ``rate_hz``."""
    w = _check_window(window)
    mean = float(w.mean())
    s = w - mean
    parts = decompose(s)
    bands = tuple(_band(name, parts[name]) for name in BAND_NAMES)
    err = float(np.max(np.abs(sum(parts.values()) - s)))
    var = float(s.var())
    return MultiscaleModel(rate_hz, w.shape[0], mean, var, r_scale * var, bands, err)


def identify_single(window: npt.ArrayLike, rate_hz: float, *, r_scale: float = 1.0) -> MultiscaleModel:
    """One AR(2) on the whole mean-removed window (the ``ar-skf`` reference)."""
    w = _check_window(window)
    mean = float(w.mean())
    s = w - mean
    var = float(s.var())
    return MultiscaleModel(rate_hz, w.shape[0], mean, var, r_scale * var, (_band("raw", s),), 0.0, "none", 0)


def companion(band: BandModel) -> npt.NDArray[np.float64]:
    """The 2x2 companion block [[a1, a2], [1, 0]] of eq. 2."""
    return np.array([[band.a1, band.a2], [1.0, 0.0]])


def stationary_p(model: MultiscaleModel) -> npt.NDArray[np.float64]:
    """Initial P: block-diagonal stationary covariance, P = Phi P Phi^T + Gamma Q Gamma^T
    solved per companion block (the bands' noises are independent, so the joint
    stationary covariance is block-diagonal)."""
    nb = len(model.bands)
    p = np.zeros((2 * nb, 2 * nb))
    for i, b in enumerate(model.bands):
        # AR(2) autocovariances: g0 = q (1 - a2) / ((1 + a2) ((1 - a2)^2 - a1^2)), g1 = a1 g0 / (1 - a2)
        den = (1 + b.a2) * ((1 - b.a2) ** 2 - b.a1**2)
        g0 = b.q * (1 - b.a2) / den if den > 0 else b.q * 1e3
        g1 = b.a1 * g0 / (1 - b.a2)
        if not (math.isfinite(g0) and g0 > 0):
            g0, g1 = b.q, 0.0
        p[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = [[g0, g1], [g1, g0]]
    return p
