"""Overlapping Allan deviation and the IEEE Std 952 five-term noise fit.

References: IEEE Std 952-1997 (R2008), *IEEE Standard Specification Format Guide and
Test Procedure for Single-Axis Interferometric Fiber Optic Gyros*, Annex C ("Allan
variance"); the same model is used for MEMS rate gyros.

Allan variance of a rate record ``Omega`` sampled at ``tau0 = 1 / rate_hz`` (deg/s), for
cluster time ``tau = m tau0``, computed overlapping (every start index) from the angle
``theta_k = tau0 * sum_{i<k} Omega_i``::

    AVAR(tau) = 1 / (2 tau^2 (M - 2m)) * sum_k (theta_{k+2m} - 2 theta_{k+m} + theta_k)^2

with ``M = n + 1`` angle samples (:func:`overlapping_adev`; the same estimator as
``allantools.oadev`` with ``data_type="freq"``, which the tests compare it against).
``ADEV = sqrt(AVAR)`` is in deg/s.

Five-term model (IEEE 952 C.1-C.5), every coefficient non-negative::

    AVAR(tau) = 3 Q^2 / tau^2      Q  quantisation noise      ADEV slope -1    [deg]
              + N^2 / tau          N  angle random walk       ADEV slope -1/2  [deg/s/sqrt(Hz)]
              + (2 ln2 / pi) B^2   B  bias instability        flat             [deg/s]
              + K^2 tau / 3        K  rate random walk        ADEV slope +1/2  [deg/s/sqrt(s)]
              + R^2 tau^2 / 2      R  rate ramp               ADEV slope +1    [deg/s^2]

The fit is linear in ``c = (Q^2, N^2, B^2, K^2, R^2)``: a non-negative least-squares
(``scipy.optimize.nnls``) of the AVAR basis, each row weighted by ``1 / AVAR(tau)`` so
that every tau counts by its relative error rather than its magnitude, times
``sqrt(K - 1)`` (``K`` independent clusters at that tau): the AVAR estimate's standard
deviation is about ``AVAR sqrt(2 / (K - 1))``, so the weight is its inverse up to a
constant.  Without the cluster factor the few-cluster long-tau points pull K and B
about by their scatter (measured on seeded white + random-walk records: K low by
~13 % on average, spurious B; with it, N within 1 % and K within ~10 %).

A number out of a fit is not a measurement: a term whose asymptote never carries a
leading share of the modelled AVAR anywhere inside the fitted tau range (a rate ramp
in a one-hour record, quantisation behind white noise) is reported as *not constrained*, with an
upper bound (the largest coefficient the measured curve allows anywhere in the range)
instead of a value to be quoted.

Units: everything here is deg/s based (``*_dps``).  :class:`NoiseTerm` also carries the
conventional unit: Q in urad and arcsec, N in deg/sqrt(h), B in deg/h, K in deg/h^1.5,
R in deg/h^2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import nnls

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: B's flat AVAR level is (2 ln2 / pi) B^2, so ADEV_min = sqrt(2 ln2 / pi) B = 0.664 B.
B_FACTOR = math.sqrt(2.0 * math.log(2.0) / math.pi)
#: order of the five terms everywhere in this module
TERM_SYMBOLS = ("Q", "N", "B", "K", "R")
#: ADEV log-log slope of each term
TERM_SLOPES = {"Q": -1.0, "N": -0.5, "B": 0.0, "K": 0.5, "R": 1.0}
TERM_NAMES = {
    "Q": "quantisation noise",
    "N": "angle random walk",
    "B": "bias instability",
    "K": "rate random walk",
    "R": "rate ramp",
}
#: base (deg/s based) unit of each term
BASE_UNITS = {"Q": "deg", "N": "deg/s/sqrt(Hz)", "B": "deg/s", "K": "deg/s/sqrt(s)", "R": "deg/s^2"}
#: conventional unit of each term and the factor from the base unit
CONVENTIONAL = {
    "Q": ("urad", math.pi / 180.0 * 1e6),
    "N": ("deg/sqrt(h)", 60.0),  # deg/sqrt(s) * sqrt(3600 s/h)
    "B": ("deg/h", 3600.0),
    "K": ("deg/h^1.5", 3600.0**1.5),
    "R": ("deg/h^2", 3600.0**2),
}
ARCSEC_PER_DEG = 3600.0

#: the fit uses taus with at least this many independent (non-overlapping) clusters
#: (relative ADEV uncertainty 1/sqrt(2 (9 - 1)) = 25 %)
MIN_CLUSTERS = 9
#: relative AVAR error floor for the model itself (real curves are not exactly five
#: power laws), added in quadrature to the statistical error in the fit weights
MODEL_ERROR = 0.1
#: a term must be the largest of the five at this many fitted taus to count as measured
#: (a slope needs two points; one end point alone is what a ramp fitted to a bump does)
MIN_LEAD_TAUS = 2


def avar_basis(tau_s: npt.ArrayLike) -> FloatArray:
    """The five AVAR basis functions at ``tau_s`` as columns (Q, N, B, K, R):
    ``3/tau^2, 1/tau, 2 ln2/pi, tau/3, tau^2/2``; AVAR = basis @ (Q^2, N^2, B^2, K^2, R^2)."""
    t = np.asarray(tau_s, dtype=np.float64).reshape(-1)
    return np.column_stack(
        [3.0 / t**2, 1.0 / t, np.full_like(t, B_FACTOR**2), t / 3.0, t**2 / 2.0]
    )


@dataclass(frozen=True, slots=True)
class AllanDeviation:
    """An overlapping Allan deviation curve of one axis (all arrays the same length).

    ``tau_s``         cluster times, s (multiples of the sample period).
    ``adev_dps``      overlapping Allan deviation, deg/s.
    ``adev_err_dps``  1-sigma uncertainty of ``adev_dps``: ``adev / sqrt(2 (K - 1))`` with
                      ``K = floor(n_samples / m)`` independent clusters (IEEE 952 C.6 /
                      El-Sheimy et al. 2008); conservative for the overlapping estimator.
                      allantools' own ``adev / sqrt(n)`` counts overlapping, correlated
                      terms as independent and is far too small at long tau.
    ``n``             number of overlapping second differences averaged at each tau.
    ``clusters``      ``K`` above, independent clusters at each tau.
    ``rate_hz``       sample rate the curve was computed for; ``n_samples`` the record length.
    """

    tau_s: FloatArray
    adev_dps: FloatArray
    adev_err_dps: FloatArray
    n: IntArray
    clusters: IntArray
    rate_hz: float
    n_samples: int

    @property
    def avar_dps2(self) -> FloatArray:
        """Allan variance, (deg/s)^2."""
        return self.adev_dps**2

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.rate_hz


def overlapping_adev(rate: FloatArray, rate_hz: float,
                     taus: str | FloatArray = "octave") -> tuple[FloatArray, FloatArray, IntArray]:
    """Overlapping Allan deviation of a finite rate record (the module docstring's AVAR).

    ``rate`` (any unit; ADEV comes out in the same unit) sampled at ``rate_hz``.  The angle is
    ``theta = [0, cumsum(rate - mean(rate)) / rate_hz]`` (``M = n + 1`` samples; the mean is
    removed first for precision, which changes no second difference).  ``taus``: ``"octave"``,
    cluster sizes ``m = 1, 2, 4, ... <= 2^floor(log2 M)``, or cluster times in s rounded to
    ``m = round(tau rate_hz)``; sizes outside ``1 <= m < M`` are dropped, duplicates merged.
    Returns ``(tau_s, adev, n)`` for the sizes with ``n = M - 2m > 1`` second differences
    (allantools' ``oadev`` convention, so the two agree to rounding)."""
    y = np.asarray(rate, np.float64).reshape(-1)
    theta = np.empty(y.size + 1)
    theta[0] = 0.0
    np.cumsum(y - y.mean(), out=theta[1:])
    theta /= rate_hz
    n_angle = theta.size
    if isinstance(taus, str):
        if taus != "octave":
            raise ValueError(f"taus must be 'octave' or cluster times in s, got {taus!r}")
        m_all = 2.0 ** np.arange(int(math.floor(math.log2(n_angle))) + 1)
    else:
        m_all = np.round(np.asarray(taus, np.float64).reshape(-1) * rate_hz)
    m_ok = np.unique(m_all[(m_all > 0) & (m_all < n_angle)]).astype(np.int64)
    m_ok = m_ok[n_angle - 2 * m_ok > 1]
    adev = np.empty(m_ok.size)
    for i, m in enumerate(m_ok.tolist()):
        d = theta[2 * m :] - 2.0 * theta[m : n_angle - m] + theta[: n_angle - 2 * m]
        adev[i] = math.sqrt(float(np.dot(d, d)) / (2.0 * d.size)) * rate_hz / m
    return m_ok / float(rate_hz), adev, (n_angle - 2 * m_ok).astype(np.int64)


def allan_deviation(
    rate_dps: npt.ArrayLike, rate_hz: float, taus: str | Sequence[float] | FloatArray = "octave"
) -> AllanDeviation:
    """Overlapping ADEV of a rate record in deg/s sampled at ``rate_hz``.

    ``taus``: ``"octave"`` (tau0 * 2^k, see :func:`overlapping_adev`) or explicit cluster
    times in s, rounded to multiples of 1/rate_hz (taus that are not achievable are
    dropped).  Raises ValueError for a non-finite sample,
    fewer than 3 samples or a non-positive rate.
    """
    y = np.asarray(rate_dps, dtype=np.float64).reshape(-1)
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    if y.size < 3:
        raise ValueError(f"need at least 3 samples for an Allan deviation, got {y.size}")
    if not np.isfinite(y).all():
        raise ValueError("rate record holds NaN or inf")
    tau_arg: str | FloatArray = taus if isinstance(taus, str) else np.asarray(taus, np.float64)
    tau, adev, n_arr = overlapping_adev(y, rate_hz, tau_arg)
    keep = np.isfinite(adev) & (n_arr > 0)
    tau, adev, n_arr = tau[keep], adev[keep], n_arr[keep]
    m = np.rint(tau * rate_hz).astype(np.int64)
    clusters = y.size // np.maximum(m, 1)
    err = adev / np.sqrt(2.0 * np.maximum(clusters - 1, 1))
    return AllanDeviation(tau, adev, err, n_arr, clusters.astype(np.int64), float(rate_hz), y.size)


@dataclass(frozen=True, slots=True)
class NoiseTerm:
    """One IEEE 952 term of a five-term fit.

    ``value``           coefficient in the base unit ``unit`` (deg/s based; see module doc).
    ``conventional``    the same in ``conventional_unit`` (Q: urad, N: deg/sqrt(h),
                        B: deg/h, K: deg/h^1.5, R: deg/h^2).
    ``arcsec``          Q only: the quantisation coefficient in arcsec (NaN for the others).
    ``constrained``     True when the fitted tau range constrains the term: the NNLS
                        coefficient is non-zero and the term is the largest of the five
                        at ``MIN_LEAD_TAUS`` or more fitted taus (its slope region lies
                        in the data).
    ``share``           the largest share of the modelled AVAR the term carries in range.
    ``upper_bound``     largest coefficient (base unit) the measured ADEV allows anywhere
                        in the fitted range: ``min_tau sqrt(AVAR(tau) / basis(tau))``.
    ``note``            why a term is not constrained ("" when it is).
    """

    symbol: str
    name: str
    slope: float
    value: float
    unit: str
    conventional: float
    conventional_unit: str
    arcsec: float
    constrained: bool
    share: float
    upper_bound: float
    note: str

    def describe(self) -> str:
        """``N = 2.45 deg/sqrt(h) (0.0409 deg/s/sqrt(Hz))`` or the not-constrained form."""
        if self.constrained:
            extra = f", {self.arcsec:.3g} arcsec" if self.symbol == "Q" else ""
            return (
                f"{self.symbol} = {self.conventional:.4g} {self.conventional_unit}"
                f" ({self.value:.4g} {self.unit}{extra})"
            )
        bound = self.upper_bound * CONVENTIONAL[self.symbol][1]
        return (
            f"{self.symbol}: not constrained, {self.note}; "
            f"upper bound {bound:.3g} {self.conventional_unit}"
        )


@dataclass(frozen=True, slots=True)
class SlopeReadings:
    """The classic graphical readings of an ADEV curve, for cross-checking the fit.

    ``n_dps_rt_hz``  N: the slope -1/2 line through the segment (two adjacent taus) nearest
                     tau = 1 s whose local slope is within 0.1 of -1/2 (else the segment
                     closest to -1/2), read at tau = 1 s (deg/s/sqrt(Hz)).
    ``b_dps``        B: minimum ADEV / 0.664 (deg/s); ``tau_min_s`` where the minimum is.
    ``k_dps_rt_s``   K: the slope +1/2 line, chosen the same way, read at tau = 3 s
                     (deg/s/sqrt(s)); NaN when no segment of the curve rises with a
                     slope within 0.25 of +1/2.
    ``*_slope``      the local slope of the segment each line was read from.
    """

    n_dps_rt_hz: float
    n_slope: float
    b_dps: float
    tau_min_s: float
    k_dps_rt_s: float
    k_slope: float

    @property
    def n_deg_rt_h(self) -> float:
        return self.n_dps_rt_hz * CONVENTIONAL["N"][1]

    @property
    def b_deg_h(self) -> float:
        return self.b_dps * CONVENTIONAL["B"][1]

    @property
    def k_deg_h15(self) -> float:
        return self.k_dps_rt_s * CONVENTIONAL["K"][1]


@dataclass(frozen=True, slots=True)
class NoiseFit:
    """The five-term fit of one ADEV curve.

    ``terms``            Q, N, B, K, R in that order (:class:`NoiseTerm`).
    ``coeffs``           the NNLS solution (Q^2, N^2, B^2, K^2, R^2), base units squared.
    ``tau_min_s``/``tau_max_s``  the tau range fitted; ``n_taus`` how many taus.
    ``rms_rel_residual`` RMS of (model - AVAR) / AVAR over the fitted taus.
    ``slopes``           the classic slope readings (:class:`SlopeReadings`).
    """

    terms: tuple[NoiseTerm, NoiseTerm, NoiseTerm, NoiseTerm, NoiseTerm]
    coeffs: tuple[float, float, float, float, float]
    tau_min_s: float
    tau_max_s: float
    n_taus: int
    rms_rel_residual: float
    slopes: SlopeReadings

    def term(self, symbol: str) -> NoiseTerm:
        """The term named ``symbol`` (one of Q, N, B, K, R)."""
        return self.terms[TERM_SYMBOLS.index(symbol)]

    def model_avar(self, tau_s: npt.ArrayLike) -> FloatArray:
        """Modelled AVAR at ``tau_s``, (deg/s)^2."""
        return avar_basis(tau_s) @ np.asarray(self.coeffs)

    def model_adev(self, tau_s: npt.ArrayLike) -> FloatArray:
        """Modelled ADEV at ``tau_s``, deg/s."""
        return np.sqrt(self.model_avar(tau_s))

    def term_adev(self, symbol: str, tau_s: npt.ArrayLike) -> FloatArray:
        """ADEV asymptote of one term alone at ``tau_s``, deg/s."""
        i = TERM_SYMBOLS.index(symbol)
        return np.sqrt(avar_basis(tau_s)[:, i] * self.coeffs[i])


def slope_readings(ad: AllanDeviation) -> SlopeReadings:
    """Read N, B and K off the curve the classic way (see :class:`SlopeReadings`)."""
    lt, la = np.log10(ad.tau_s), np.log10(ad.adev_dps)
    if lt.size < 2:
        raise ValueError("need at least two taus to read slopes")
    local = np.diff(la) / np.diff(lt)

    mid = 0.5 * (lt[:-1] + lt[1:])

    def line_at(target: float, tau_read: float) -> tuple[float, float]:
        # of the segments within 0.1 of the slope, the one nearest tau_read (short,
        # well-averaged segments beat a chance slope in the noisy tail); else the closest
        near = np.flatnonzero(np.abs(local - target) <= 0.1)
        if near.size:
            i = int(near[np.argmin(np.abs(mid[near] - math.log10(tau_read)))])
        else:
            i = int(np.argmin(np.abs(local - target)))
        # the fixed-slope line through both ends of segment i (least squares in log-log)
        offset = float(np.mean(la[i : i + 2] - target * lt[i : i + 2]))
        return 10.0 ** (offset + target * math.log10(tau_read)), float(local[i])

    n_val, n_slope = line_at(-0.5, 1.0)
    k_val, k_slope = line_at(0.5, 3.0)
    if abs(k_slope - 0.5) > 0.25:
        k_val = math.nan
    # on the K line ADEV = K sqrt(tau / 3), so its value at tau = 3 s is K itself
    imin = int(np.argmin(ad.adev_dps))
    return SlopeReadings(
        n_dps_rt_hz=n_val,
        n_slope=n_slope,
        b_dps=float(ad.adev_dps[imin]) / B_FACTOR,
        tau_min_s=float(ad.tau_s[imin]),
        k_dps_rt_s=k_val,
        k_slope=k_slope,
    )


def fit_noise_terms(ad: AllanDeviation, min_clusters: int = MIN_CLUSTERS) -> NoiseFit:
    """Weighted non-negative least-squares fit of the five IEEE 952 terms to ``ad``.

    Uses the taus with at least ``min_clusters`` independent clusters (all taus if fewer
    than three qualify).  Rows of the AVAR basis and the AVAR itself are multiplied by
    ``sqrt(K - 1) / AVAR(tau)``: the fit minimises the relative AVAR residual in units of
    its own statistical scatter.
    """
    sel = ad.clusters >= min_clusters
    if int(sel.sum()) < 3:
        sel = np.ones_like(sel, dtype=bool)
    tau = ad.tau_s[sel]
    avar = ad.avar_dps2[sel]
    if tau.size == 0 or not (avar > 0).all():
        raise ValueError("the Allan deviation has no positive values to fit")
    basis = avar_basis(tau)
    rel_sd = np.hypot(np.sqrt(2.0 / (ad.clusters[sel] - 1.0)), MODEL_ERROR)
    weight = 1.0 / (avar * rel_sd)
    # scale columns to order one so NNLS is well conditioned, then undo
    scale = 1.0 / np.max(basis * weight[:, None], axis=0)
    sol, _ = nnls(basis * weight[:, None] * scale, avar * weight)
    coeffs = sol * scale
    model = basis @ coeffs
    rel = (model - avar) / avar
    share = basis * coeffs / model[:, None]
    leader = np.argmax(share, axis=1)
    bound = np.sqrt(np.min(avar[:, None] / basis, axis=0))
    terms = []
    for i, sym in enumerate(TERM_SYMBOLS):
        value = math.sqrt(coeffs[i])
        top = float(np.max(share[:, i]))
        constrained = coeffs[i] > 0 and int(np.sum(leader == i)) >= MIN_LEAD_TAUS
        if constrained:
            note = ""
        elif coeffs[i] == 0:
            note = f"fit put it at zero over tau {tau[0]:.3g}-{tau[-1]:.3g} s"
        else:
            note = (
                f"the largest term at fewer than {MIN_LEAD_TAUS} taus in"
                f" {tau[0]:.3g}-{tau[-1]:.3g} s (at most {100 * top:.0f} % of the modelled AVAR)"
            )
        unit, factor = CONVENTIONAL[sym]
        terms.append(
            NoiseTerm(
                symbol=sym,
                name=TERM_NAMES[sym],
                slope=TERM_SLOPES[sym],
                value=value,
                unit=BASE_UNITS[sym],
                conventional=value * factor,
                conventional_unit=unit,
                arcsec=value * ARCSEC_PER_DEG if sym == "Q" else math.nan,
                constrained=bool(constrained),
                share=top,
                upper_bound=float(bound[i]),
                note=note,
            )
        )
    return NoiseFit(
        terms=(terms[0], terms[1], terms[2], terms[3], terms[4]),
        coeffs=(float(coeffs[0]), float(coeffs[1]), float(coeffs[2]), float(coeffs[3]),
                float(coeffs[4])),
        tau_min_s=float(tau[0]),
        tau_max_s=float(tau[-1]),
        n_taus=int(tau.size),
        rms_rel_residual=float(np.sqrt(np.mean(rel**2))),
        slopes=slope_readings(ad),
    )
