"""``ms-rate``: gyrod's default, a rate-preserving multiscale fuzzy-adaptive Kalman filter.

Derivation and equation numbers: ``docs/rate-preserving-filter.md``.  In short:

* the measurement is z = omega + b + v (eq. 1): true rate omega, slowly wandering bias b, noise v
  of variance R identified on the still window;
* a **rest / motion** decision (eq. 6-8): at rest omega = 0, the output is 0 and the bias is
  tracked, b <- b + g_b (z - b) (eq. 5); motion is declared when an EWMA of z - b at any of the
  dyadic scales tau_j = 2^(2j) samples leaves k_on sigma_j, the sigma_j being measured per scale
  on the still window (the multiscale noise model);
* in motion the bias is frozen and a Kalman filter follows the rate at gain 1.  Its motion
  model (``RateFilterSettings.model``) is by default the **band model** (eq. 2b-2c), 8 states:
  omega = c + s, a type-2 level c (white noise on its second derivative; states c, c') plus a
  band-limited part s (white noise through a Butterworth of order ``band_order`` = 6 and corner
  ``band_hz`` = 2.5 Hz; states s .. s^(5)), ordered x = [c + s, c', s', ..., s^(5), s] so that
  omega is the first state; band process noise q = R 10^lambda, the level's lambda capped at
  ``level_lam_max``.  ``model = "poly"`` (eq. 2-4; also used where ``band_hz`` is not below
  0.8 x Nyquist) is omega and its ``order`` - 1 derivatives (3 states by default) with white noise
  on the order-th, q = q_ref 10^lambda.  Either way lambda is steered by a **fuzzy controller**
  over many decades (eq. 9-11) from the mean and variance of the normalised innovations: it
  lowers q while the innovations stay consistent (trust the model, smooth) and raises it when
  they are biased or too large (trust the measurement);
* motion ends when the filter itself is sure that |omega| < rest_rate (eq. 8), held for
  rest_hold_s, or (eq. 8b) when a short bout (declared at scale <= ``quiet_max_trigger``: a
  knock, not a slow turn) sees every scale j >= 1 quiet again (|EWMA_j| <= quiet_k sigma_j) for
  ``quiet_hold_s``; the scales' memory is then kept within +-quiet_clamp sigma_j.  In motion
  the quiet test's scales take each sample clipped to +-k_on sigma_0 (eq. 8b'), so a knock's
  few large samples do not hold the long scales out of quiet;
* rest is only declared, and kept, where what arrives is noise-sized (eq. 8c): an EWMA of
  |z - b - line| (``loud_tau_s``) above ``loud_on`` x the still window's E|v| starts motion
  and one above ``loud_off`` x forbids rest, so broadband vibration is never zeroed;
* while lambda sits at its cap for ``passthrough_s`` the motion is beyond the model and the
  output is the bias-compensated measurement itself (pass-through, eq. 11b), never a resonant
  or shrunk version of it; a gate restart inside the bout keeps the pass-through state (eq. 11b'):
  it puts lambda back at its cap;
* **vibration lines** (eq. 12-13): a :class:`LineSearch` FFT (``vib_window_s``, Hann, every half
  window) of z - b finds narrow lines at or above ``vib_min_hz`` that stand ``vib_detect`` x
  above both their +-12-bin neighbourhood and the still window's own noise spectrum (the
  ADIS16405 z axis has a 20-22 Hz noise hump that is not a line), with a sine amplitude of at
  least ``vib_min_dps``; each line (at most ``MAX_LINES``) is tracked by a phasor Kalman filter
  of bandwidth ~``vib_bw_hz`` on z - b; the rate model sees z minus the lines and the output
  adds them back, so a line is passed at gain 1 and its noise is not.  Lines already in the
  still window (vibration from power-on) are fitted, removed before R and the sigma_j are
  measured, and tracked from the first sample.

The hot loop is one compiled function over a block (numba's JIT, or the same source built ahead
of time by ``gyrod kernels --build``: :mod:`gyrod.estimators.jit`); all state is in two float64 arrays, so any
split of a record into blocks gives bit-identical output and ``get_state`` is plain lists.
Units: rad/s at the interface, internally rad/s too; settings named with their units.

Size (~1,090 lines), kept in one module for now: the state and parameter vector layouts (the
index constants below) are shared by the settings, the numba kernel, the line search and the
host class; split, one layout would be spread over files that must change together.  The next
split is the layout constants into their own module, then the line search beside them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from gyrod.estimators.filtering import AxisOutput, BoolArray, FloatArray
from gyrod.estimators.jit import njit
from gyrod.estimators.ring_kernel import line_push
from gyrod.samples import RAD_PER_DEG
from gyrod.warmup import COLOUR_MAX, window_colour_index

#: number of dyadic detector scales: tau_j = 4**j samples, j = 0..N_SCALES-1
N_SCALES = 7

# ---- state vector layout ------------------------------------------------------------------
#: the band model is used only when its corner is below this fraction of Nyquist
BAND_MAX_NYQUIST_FRACTION = 0.8
#: rate-model states (at most): band model of order <= NX - 1 plus the level
NX = 8
S_MODE, S_B, S_LAM, S_M, S_V, S_HOLD, S_NREST = range(7)
S_X = 7  # NX rate-model states
S_P = S_X + NX  # NX x NX covariance, row-major
S_E0 = S_P + NX * NX  # EWMAs of z - b at the N_SCALES scales
S_QUIET = S_E0 + N_SCALES  # consecutive motion samples in which every scale is quiet again
S_TRIG = S_QUIET + 1  # the shortest scale that declared the motion bout
S_ABS = S_TRIG + 1  # EWMA of |z - b - line|: the size of what arrives (rest is only where it is noise-sized)
S_PTC = S_ABS + 1  # motion samples with lambda at its cap in a row
S_PT = S_PTC + 1  # 1 while the motion is beyond the model: the output is the measurement (pass-through)
#: tracked vibration lines: per line [on, cos theta, sin theta, c, s, P_cc, P_cs, P_ss]
MAX_LINES = 2
LINE_LEN = 8
S_L0 = S_PT + 1
STATE_LEN = S_L0 + MAX_LINES * LINE_LEN

# ---- parameter vector layout --------------------------------------------------------------
(P_T, P_R, P_QREF, P_GB, P_KON, P_LAMMIN, P_LAMMAX, P_LAMENTRY, P_AF, P_UP, P_DOWN,
 P_GATE2, P_RESTW, P_RESTK2, P_HOLDN, P_ORDER, P_LMAX, P_NLEV) = range(18)
P_F = 18  # NX x NX transition matrix
P_Q = P_F + NX * NX  # NX x NX unit process-noise matrix (q = 1)
P_QL = P_Q + NX * NX  # NX x NX unit process noise of the band model's level (q_l = 1)
P_P0 = P_QL + NX * NX  # NX x NX covariance on (re)start, for omega = y exactly known to R
P_SIG0 = P_P0 + NX * NX  # thresholds sigma_j (rad/s)
P_KOFF = P_SIG0 + N_SCALES  # quiet threshold, sigmas
P_QUIETN = P_KOFF + 1  # quiet samples that end a motion bout
P_QJMIN = P_QUIETN + 1  # first scale of the quiet test
P_QTRIGMAX = P_QJMIN + 1  # bouts declared at this scale or shorter may end by the quiet test
P_QLINE = P_QTRIGMAX + 1  # process noise of a line's phasor per sample, (rad/s)^2
P_ABSA = P_QLINE + 1  # EWMA weight of S_ABS per sample
P_ABSON = P_ABSA + 1  # S_ABS above this (rad/s) starts motion / forbids rest
P_ABSOFF = P_ABSON + 1  # ... and rest needs S_ABS below this (rad/s)
P_PTN = P_ABSOFF + 1  # samples with lambda at its cap before pass-through
P_PTLAM = P_PTN + 1  # "at its cap": lambda >= this
P_QCLAMP = P_PTLAM + 1  # scale memory kept within this many sigmas at a quiet end
P_PTOFF = P_QCLAMP + 1  # pass-through ends when lambda falls below this
PAR_LEN = P_PTOFF + 1
#: eq. 8e: the pass-through thresholds of a model that never rests sit this far below any lambda
NO_REST_LAM = 1e300


@dataclass(frozen=True, slots=True)
class RateFilterSettings:
    """Tuning of ``ms-rate`` (one tuning for every scenario and axis; defaults are the tuned values).

    ``model``             ``"band"`` (default, eq. 2b: omega = a type-2 level + a
                          Butterworth-``band_order`` process of corner ``band_hz``; lambda = log10
                          of its SNR; about 1 us/sample in motion, 5x the polynomial model) or
                          ``"poly"`` (eq. 2-4).  Where ``band_hz`` is not below 0.8 x Nyquist (a
                          2 Hz telemetry stream) the polynomial model is used.
    ``band_order``, ``band_hz``, ``level_hz``, ``start_lam``  the band model's order, corner (Hz),
                          level bandwidth at lambda = 0 (Hz) and the lambda of its start covariance.
    ``level_order``       the level's type: white noise on its 2nd (default) or 3rd derivative
                          (3 needs band_order <= 5).
    ``level_lam_max``     cap on the level's lambda (eq. 2c): lambda_l = min(lambda,
                          level_lam_max), so the level stops widening once the band part is strong.
    ``order``             states of the rate model: omega and order-1 derivatives, white noise
                          on the order-th derivative (1, 2 or 3).
    ``bias_tau_s``        time constant of bias tracking at rest (s).  Longer: less noise in b,
                          slower turns absorbed less, slower following of drift.
    ``detect_k``          motion is declared when a scale's EWMA of z - b leaves detect_k sigma_j.
    ``bias_floor_dps``    floor added to every scale's sigma_j (deg/s): the bias wander the
                          still window is too short to show (datasheet bias instability).
    ``ref_bandwidth_hz``  bandwidth of the rate filter at lambda = 0 (Hz); q_ref follows from it.
    ``lam_min, lam_max``  range of lambda = log10(q / q_ref) the fuzzy controller may use
                          (bandwidth ~ ref_bandwidth_hz 10^(lambda/4)).
    ``lam_entry``         lambda when motion starts (the filter first trusts the measurement).
    ``fuzzy_tau_s``       averaging time of the innovation statistics the fuzzy controller reads.
    ``up_dec_s``          fastest rise of lambda, decades per second (rule output PB).
    ``down_dec_s``        fastest fall of lambda, decades per second (rule output NB).
    ``gate_k``            a normalised innovation beyond gate_k restarts the filter on the
                          measurement (a rate step).
    ``rest_rate_dps``     motion ends once the filter is sure |omega| < rest_rate_dps (deg/s).
    ``rest_k``            ... sure meaning |omega_hat| + rest_k sqrt(P_omega) < rest_rate_dps.
    ``rest_hold_s``       ... continuously for rest_hold_s seconds.
    ``still_noise_max_dps``  the largest standard deviation per sample a still sensor of this
                          kind may have (deg/s; the sensor profile's plausibility bound,
                          :meth:`gyrod.warmup.SensorProfile.noise_bound_rad_s`): R, the scale
                          sigmas and the loud thresholds are identified no larger than that
                          bound implies (eq. 8d), so a window whose noise came out larger
                          (motion in it) cannot make wobble look like rest.  inf: no bound.
    """

    model: str = "band"
    order: int = 3
    band_order: int = 6
    band_hz: float = 2.5
    level_hz: float = 3.0
    start_lam: float = 4.0
    level_order: int = 2
    level_lam_max: float = -0.5
    bias_tau_s: float = 300.0
    detect_k: float = 5.5
    bias_floor_dps: float = 0.01
    ref_bandwidth_hz: float = 1.0
    lam_min: float = -16.0
    lam_max: float = 9.0
    lam_entry: float = 9.0
    fuzzy_tau_s: float = 0.3
    up_dec_s: float = 14.0
    down_dec_s: float = 4.0
    gate_k: float = 6.0
    rest_rate_dps: float = 0.05
    rest_k: float = 2.0
    rest_hold_s: float = 0.3
    quiet_k: float = 5.5
    quiet_hold_s: float = 0.5
    quiet_min_scale: int = 1
    quiet_max_trigger: int = 3
    quiet_clamp: float = 2.0
    loud_tau_s: float = 0.5
    loud_on: float = 1.45
    loud_off: float = 1.25
    passthrough_s: float = 0.1
    passthrough_exit_dec: float = 1.5
    vib_lines: int = 2
    vib_min_hz: float = 4.0
    vib_window_s: float = 10.0
    vib_detect: float = 15.0
    vib_keep: float = 5.0
    vib_confirm: int = 3
    vib_drop: int = 3
    vib_bw_hz: float = 0.3
    vib_min_dps: float = 0.45
    still_noise_max_dps: float = math.inf


# ---- the compiled core -------------------------------------------------------------------


@njit(cache=True, inline="always")
def _tri(x: float, lo: float, mid: float, hi: float) -> float:
    """Triangular membership with peak at mid; shoulders saturate when lo == mid or mid == hi."""
    if x <= mid:
        if lo == mid:
            return 1.0
        if x <= lo:
            return 0.0
        return (x - lo) / (mid - lo)
    if hi == mid:
        return 1.0
    if x >= hi:
        return 0.0
    return (hi - x) / (hi - mid)


@njit(cache=True)
def _fuzzy_step(zm: float, lv: float, up: float, down: float) -> float:
    """Rule table (eq. 10): inputs |z-score of innovation mean| and log2(variance ratio);
    output d lambda per sample, defuzzified by weighted average (eq. 11)."""
    mz = (_tri(zm, 0.0, 0.0, 2.0), _tri(zm, 0.0, 2.0, 4.0), _tri(zm, 2.0, 4.0, 4.0))
    mv = (_tri(lv, -1.0, -1.0, 0.0), _tri(lv, -1.0, 0.0, 1.5), _tri(lv, 0.0, 1.5, 1.5))
    nb, ns, ze, ps, pb = -down, -0.25 * down, 0.0, 0.1 * up, up
    # rows: variance N, Z, P; columns: mean Z, S, B
    table = ((nb, ns, ps), (ns, ze, pb), (ps, pb, pb))
    num = 0.0
    den = 0.0
    for i in range(3):
        for j in range(3):
            w = mv[i] * mz[j]
            num += w * table[i][j]
            den += w
    if den <= 0.0:
        return 0.0
    return num / den


@njit(cache=True)
def _clear_rate_model(st: FloatArray) -> None:
    """Zero the rate model (x, P) and the bout's counters (hold, quiet, pass-through)."""
    st[S_HOLD] = 0.0
    st[S_QUIET] = 0.0
    st[S_PTC] = 0.0
    st[S_PT] = 0.0
    for i in range(NX):
        st[S_X + i] = 0.0
    for i in range(NX * NX):
        st[S_P + i] = 0.0


@njit(cache=True)
def _rest_reset(st: FloatArray) -> None:
    st[S_MODE] = 0.0
    st[S_NREST] = 0.0
    _clear_rate_model(st)
    for j in range(N_SCALES):
        st[S_E0 + j] = 0.0


@njit(cache=True)
def _rest_quiet(st: FloatArray, par: FloatArray) -> None:
    """A short bout ends because the data are quiet again at every scale: rest.  The scales'
    memory is kept but pulled within +-quiet_clamp sigma_j, so a slow turn still building up
    at a long scale is not forgotten, while the transient's own area does not start a new
    bout a moment later."""
    st[S_MODE] = 0.0
    _clear_rate_model(st)
    for j in range(N_SCALES):
        lim = par[P_QCLAMP] * par[P_SIG0 + j]
        st[S_E0 + j] = min(max(st[S_E0 + j], -lim), lim)


@njit(cache=True)
def _motion_start(st: FloatArray, par: FloatArray, y: float) -> None:
    """Motion begins (or a rate step): restart the rate model on the measurement y."""
    n = int(par[P_ORDER])
    st[S_MODE] = 1.0
    st[S_LAM] = par[P_LAMENTRY]
    _clear_rate_model(st)
    st[S_X] = y
    for i in range(n):
        for j in range(n):
            st[S_P + i * NX + j] = par[P_P0 + i * NX + j]
    st[S_M] = 0.0
    st[S_V] = 1.0


@njit(cache=True)
def _run_block(
    z: FloatArray, usable: BoolArray, st: FloatArray, par: FloatArray,
    out_w: FloatArray, out_b: FloatArray, out_alpha: FloatArray,
    out_nu: FloatArray, out_s: FloatArray, out_mov: BoolArray, out_line: FloatArray,
) -> None:
    n = int(par[P_ORDER])
    nl = int(par[P_NLEV])
    r = par[P_R]
    af = par[P_AF]
    x = np.empty(NX)
    p = np.empty((NX, NX))
    fp = np.empty((NX, NX))
    kg = np.empty(NX)
    f = np.empty((NX, NX))
    q1 = np.empty((NX, NX))
    q2 = np.empty((NX, NX))
    for i in range(NX):
        for j in range(NX):
            f[i, j] = par[P_F + i * NX + j]
            q1[i, j] = par[P_Q + i * NX + j]
            q2[i, j] = par[P_QL + i * NX + j]
    for k in range(z.shape[0]):
        ok = usable[k] and math.isfinite(z[k])
        nu = math.nan
        sv = math.nan
        # ---- vibration lines (eq. 12): rotate each phasor, update on z - b - the other lines
        line = 0.0
        nlines = 0
        for li in range(MAX_LINES):
            o = S_L0 + li * LINE_LEN
            if st[o] != 0.0:
                nlines += 1
                cs, sn = st[o + 1], st[o + 2]
                c0, s0 = st[o + 3], st[o + 4]
                st[o + 3] = cs * c0 - sn * s0
                st[o + 4] = sn * c0 + cs * s0
                a00, a01, a11 = st[o + 5], st[o + 6], st[o + 7]
                # P = Rot P Rot' + q I
                b00 = cs * cs * a00 - 2 * cs * sn * a01 + sn * sn * a11
                b01 = cs * sn * (a00 - a11) + (cs * cs - sn * sn) * a01
                b11 = sn * sn * a00 + 2 * cs * sn * a01 + cs * cs * a11
                st[o + 5] = b00 + par[P_QLINE]
                st[o + 6] = b01
                st[o + 7] = b11 + par[P_QLINE]
                line += st[o + 3]
        if nlines and ok:
            # the lines see the whole bias-compensated measurement: motion below vib_min_hz
            # leaks into a narrow tracker only slightly, and what leaks is added back below
            nul = z[k] - st[S_B] - line
            sl = r
            for li in range(MAX_LINES):
                o = S_L0 + li * LINE_LEN
                if st[o] != 0.0:
                    sl += st[o + 5]
            line = 0.0
            for li in range(MAX_LINES):
                o = S_L0 + li * LINE_LEN
                if st[o] != 0.0:
                    k0 = st[o + 5] / sl
                    k1 = st[o + 6] / sl
                    st[o + 3] += k0 * nul
                    st[o + 4] += k1 * nul
                    a00, a01, a11 = st[o + 5], st[o + 6], st[o + 7]
                    st[o + 5] = a00 - k0 * a00
                    st[o + 6] = a01 - k0 * a01
                    st[o + 7] = a11 - k1 * a01
                    line += st[o + 3]
        zk = z[k] - line
        loud = False
        if ok:
            st[S_ABS] += par[P_ABSA] * (abs(zk - st[S_B]) - st[S_ABS])
            loud = st[S_ABS] > par[P_ABSOFF]
        if st[S_MODE] == 0.0:
            # ---- rest: omega = 0, track bias (eq. 5), watch the scales (eq. 6-7)
            if ok:
                y = zk - st[S_B]
                nu = y
                sv = r
                trig = -1
                for j in range(N_SCALES):
                    a = 1.0 / (4.0**j)
                    e = st[S_E0 + j] + a * (y - st[S_E0 + j])
                    st[S_E0 + j] = e
                    if trig < 0 and abs(e) > par[P_KON] * par[P_SIG0 + j]:
                        trig = j
                if trig < 0 and st[S_ABS] > par[P_ABSON]:
                    trig = 0  # more than noise arrives, though no scale's mean moved: vibration
                if trig >= 0:
                    _motion_start(st, par, y)
                    st[S_TRIG] = trig
                else:
                    st[S_B] += par[P_GB] * y
                    st[S_NREST] += 1.0
        else:
            # ---- motion: rate model with fuzzy-steered process noise (eq. 2-4, 9-11)
            q = par[P_QREF] * 10.0 ** st[S_LAM]
            ql = par[P_QREF] * 10.0 ** min(st[S_LAM], par[P_LMAX])  # the level's lambda (eq. 2c)
            # predict x = F x, P = F P F' + q Q1 (upper triangle, mirrored)
            for i in range(n):
                acc = 0.0
                for j in range(n):
                    acc += f[i, j] * st[S_X + j]
                x[i] = acc
            for i in range(n):
                for j in range(n):
                    acc = 0.0
                    for m in range(n):
                        acc += f[i, m] * st[S_P + m * NX + j]
                    fp[i, j] = acc
            for i in range(n):
                for j in range(i, n):
                    acc = q * q1[i, j]
                    if j < nl:  # the level's noise sits in its own leading block
                        acc += ql * q2[i, j]
                    for m in range(n):
                        acc += fp[i, m] * f[j, m]
                    p[i, j] = acc
                    p[j, i] = acc
            if ok:
                y = zk - st[S_B]
                nu = y - x[0]
                sv = p[0, 0] + r
                e2 = nu * nu / sv
                if e2 > par[P_GATE2]:
                    # a restart inside the bout keeps the pass-through state (eq. 11b'):
                    # lambda restarts at lam_entry, at its cap, so "at the cap" goes on
                    ptc, pt = st[S_PTC], st[S_PT]
                    _motion_start(st, par, y)
                    st[S_PTC], st[S_PT] = ptc, pt
                    for i in range(n):
                        x[i] = st[S_X + i]
                        for j in range(n):
                            p[i, j] = st[S_P + i * NX + j]
                else:
                    en = nu / math.sqrt(sv)
                    st[S_M] += af * (en - st[S_M])
                    st[S_V] += af * (e2 - st[S_V])
                    zm = abs(st[S_M]) * math.sqrt(2.0 / af - 1.0)
                    lv = math.log2(max(st[S_V], 1e-6))
                    lam = st[S_LAM] + _fuzzy_step(zm, lv, par[P_UP], par[P_DOWN])
                    st[S_LAM] = min(max(lam, par[P_LAMMIN]), par[P_LAMMAX])
                    if st[S_LAM] >= par[P_PTLAM]:
                        st[S_PTC] += 1.0
                        if st[S_PTC] >= par[P_PTN]:
                            st[S_PT] = 1.0
                    else:
                        st[S_PTC] = 0.0
                        if st[S_LAM] < par[P_PTOFF]:
                            st[S_PT] = 0.0
                    for i in range(n):
                        kg[i] = p[i, 0] / sv
                        x[i] += kg[i] * nu
                    for i in range(n):
                        for j in range(i, n):
                            v = p[i, j] - 0.5 * (kg[i] * p[0, j] + kg[j] * p[0, i])
                            fp[i, j] = v
                            fp[j, i] = v
                    for i in range(n):
                        for j in range(n):
                            p[i, j] = fp[i, j]
            for i in range(n):
                st[S_X + i] = x[i]
                for j in range(n):
                    st[S_P + i * NX + j] = p[i, j]
            # ---- the data look still again at every scale (the detector's hysteresis)
            quiet_end = False
            if ok and par[P_QUIETN] > 0 and st[S_TRIG] <= par[P_QTRIGMAX]:
                # a sample beyond what the shortest scale calls motion (k_on sigma_0) enters
                # the scales at that size only (eq. 8b'): a knock's few large samples do not
                # hold the long scales, and so the bout, out of quiet for seconds
                c = par[P_KON] * par[P_SIG0]
                y = min(max(zk - st[S_B], -c), c)
                quiet = True
                for j in range(N_SCALES):
                    a = 1.0 / (4.0**j)
                    e = st[S_E0 + j] + a * (y - st[S_E0 + j])
                    st[S_E0 + j] = e
                    if j >= par[P_QJMIN] and abs(e) > par[P_KOFF] * par[P_SIG0 + j]:
                        quiet = False
                st[S_QUIET] = st[S_QUIET] + 1.0 if quiet else 0.0
                quiet_end = st[S_QUIET] >= par[P_QUIETN]
            # ---- end of motion (eq. 8)
            if ok and not loud and abs(x[0]) + par[P_RESTK2] * math.sqrt(p[0, 0]) < par[P_RESTW]:
                st[S_HOLD] += 1.0
                if st[S_HOLD] >= par[P_HOLDN]:
                    _rest_reset(st)
            else:
                st[S_HOLD] = 0.0
            if quiet_end and not loud and st[S_MODE] != 0.0:
                _rest_quiet(st, par)
        if st[S_PT] != 0.0 and st[S_MODE] != 0.0 and ok:
            out_w[k] = z[k] - st[S_B]
        else:
            out_w[k] = st[S_X] + line
        out_line[k] = line
        out_b[k] = st[S_B]
        out_alpha[k] = 10.0 ** (-st[S_LAM]) if st[S_MODE] != 0.0 else 10.0 ** (-par[P_LAMMIN])
        out_nu[k] = nu
        out_s[k] = sv
        out_mov[k] = st[S_MODE] != 0.0


def _model_matrices(order: int, t: float) -> tuple[FloatArray, FloatArray]:
    """Transition F and unit process noise Q1 (white noise on the order-th derivative of
    omega, spectral density 1) of the discretised polynomial rate model (eq. 2-3), padded to
    NX x NX."""
    f = np.zeros((NX, NX))
    q = np.zeros((NX, NX))
    for i in range(order):
        for j in range(i, order):
            f[i, j] = t ** (j - i) / math.factorial(j - i)
    for i in range(order):
        for j in range(order):
            a = order - 1 - i
            b = order - 1 - j
            q[i, j] = t ** (a + b + 1) / ((a + b + 1) * math.factorial(a) * math.factorial(b))
    return f, q


def _band_matrices(m: int, band_hz: float, level_hz: float, t: float, level_order: int = 2
                   ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The band rate model (eq. 2b): omega = c + s, s a Butterworth-m process of corner
    band_hz (white noise through b0 / a(p)), c a level with white noise on its
    level_order-th derivative (a type-level_order tracker for slow motion).

    States (after the change of basis that puts omega first), L = level_order:
    x = [c + s, c', ..., c^(L-1), s', ..., s^(m-1), s].  Returns F, Q1, QL and Sigma1, all
    NX x NX: Q1 (the band part) is scaled so that the stationary variance of s is 1 at q = 1
    (so q = R 10^lambda gives s the signal-to-noise ratio 10^lambda); QL (the level) so that
    the level alone would be tracked with bandwidth ~ level_hz 10^(lambda_l/(2L)) at
    q_l = R 10^lambda_l; Sigma1 is the stationary covariance of x - [c, c', ..., 0...] at
    q = 1 (the start covariance)."""
    from gyrod.estimators import numerics as sla  # noqa: PLC0415 (numpy, not scipy)

    lo = level_order
    wc = 2.0 * math.pi * band_hz
    a = sla.butter_analog_den(m, wc)
    a = np.asarray(a, dtype=np.float64) / a[0]  # s^m + a1 s^(m-1) + ... + am
    k = m + lo  # u = [c, ..., c^(L-1), s, s', ..., s^(m-1)]
    ac = np.zeros((k, k))
    for i in range(lo - 1):
        ac[i, i + 1] = 1.0
    for i in range(lo, k - 1):
        ac[i, i + 1] = 1.0
    ac[k - 1, lo:] = -a[::-1][:m]
    bc = np.zeros((k, 1))
    bc[k - 1, 0] = a[-1]  # unit DC gain
    # stationary variance of s for unit white-noise intensity, solved on the system scaled to
    # s^(i) / wc^i (the companion matrix's entries span wc^m otherwise: a 6th-order corner
    # near 30 Hz gave a negative variance)
    dv = wc ** -np.arange(m, dtype=np.float64)
    a_s = ac[lo:, lo:] * dv[:, None] / dv[None, :]
    b_s = dv[:, None] * bc[lo:]
    sig_s = sla.solve_continuous_lyapunov(a_s, -b_s @ b_s.T) / (dv[:, None] * dv[None, :])
    bc /= math.sqrt(sig_s[0, 0])
    sig_s /= sig_s[0, 0]
    # Van Loan discretisation of the band part; the level's block in closed form (eq. 3)
    mm = np.zeros((2 * k, 2 * k))
    mm[:k, :k] = -ac
    mm[:k, k:] = bc @ bc.T
    mm[k:, k:] = ac.T
    em = sla.expm(mm * t)
    fd = em[k:, k:].T
    qd = fd @ em[:k, k:]
    qdl = np.zeros((k, k))
    qdl[:lo, :lo] = t * (2.0 * math.pi * level_hz) ** (2 * lo) * _model_matrices(lo, t)[1][:lo, :lo]
    su = np.zeros((k, k))
    su[lo:, lo:] = sig_s
    # change of basis: x = tm u
    tm = np.zeros((k, k))
    tm[0, 0] = 1.0
    tm[0, lo] = 1.0
    for i in range(1, lo):
        tm[i, i] = 1.0
    for i in range(1, m):
        tm[lo + i - 1, lo + i] = 1.0
    tm[k - 1, lo] = 1.0
    ti = np.linalg.inv(tm)
    f = np.zeros((NX, NX))
    q = np.zeros((NX, NX))
    q2 = np.zeros((NX, NX))
    s1 = np.zeros((NX, NX))
    f[:k, :k] = tm @ fd @ ti
    qx = tm @ qd @ tm.T
    q[:k, :k] = 0.5 * (qx + qx.T)
    qx = tm @ qdl @ tm.T
    q2[:k, :k] = 0.5 * (qx + qx.T)
    sx = tm @ su @ tm.T
    s1[:k, :k] = 0.5 * (sx + sx.T)
    return f, q, q2, s1


# ---- identification on the still window -------------------------------------------------


@njit(cache=True)
def _ewma_into(x: FloatArray, a: float, out: FloatArray) -> None:
    """``out[i]`` = the EWMA of ``x[:i + 1]`` with weight ``a``, from 0 (eq. 6's scale filter)."""
    acc = 0.0
    for i in range(x.shape[0]):
        acc += a * (x[i] - acc)
        out[i] = acc


#: the colour correction of a scale (its EWMA variance over white noise's) is kept within this
#: factor of the robust one (:func:`_robust_colour`, eq. 7b); chosen from the estimators'
#: spread on still 60 s windows of ADIS16405 runs 1 and 2, not from any score: their ratio's
#: 99th percentile is 1.4-1.7 at tau = 16 and 64 samples (the cap does not bind) and 2.0-2.7 at
#: 256 (it binds on a few % of still windows, lowering that scale's threshold a little), and a
#: 0.15 deg/s slow turn over 20 s of the window lifts it to 4-10 (c to 5-16)
COLOUR_CAP = 2.0
#: ... from this scale on (tau = 16 samples): slow motion barely moves the shorter ones, and the
#: median over the 4-sample means would cost 0.6 ms of a 65,536-sample refit
COLOUR_CAP_MIN_SCALE = 2


def _robust_colour(x: FloatArray, tau: int, r: float) -> float:
    """The colour correction at scale ``tau`` (samples) from differences of consecutive
    ``tau``-sample means (the Allan variance: (1/2) E[(m_k+1 - m_k)^2] = r / tau for white
    noise of variance r), robustly: the median of the squared differences over 0.4549 (the
    median of a chi-squared of one degree of freedom).  A level shift in the window (a slow
    turn) moves two differences, not the estimate, where it moves every deviation from the
    window's mean.  NaN with fewer than 8 differences."""
    k = x.size // tau
    if k < 9 or not r > 0:
        return math.nan
    m = x[: k * tau].reshape(k, tau).mean(axis=1)
    d2 = np.diff(m) ** 2
    return float(np.median(d2) / 0.4549 / 2.0 / (r / tau))


def _scale_sigmas(w: FloatArray, rate_hz: float, s: RateFilterSettings) -> tuple[float, FloatArray]:
    """R and the per-scale detector sigmas (rad/s) from a still window (eq. 6).

    Each scale's EWMA is run over the de-meaned window; where the window is at least 10
    time constants long its RMS is measured, beyond that it is extrapolated from the longest
    measured scale as colour-corrected white noise, sigma_j^2 = c R / (2 tau_j - 1), c held
    within ``COLOUR_CAP`` of the robust estimate (:func:`_robust_colour`).  The bias floor is
    added in quadrature at every scale."""
    x = w - np.mean(w)
    r = float(np.var(x))
    if not r > 0:
        r = (0.05 * RAD_PER_DEG) ** 2 / 12.0
    sig = np.empty(N_SCALES)
    c_last = 1.0
    for j in range(N_SCALES):
        tau = 4.0**j
        white = r / (2.0 * tau - 1.0)
        if x.size >= 10 * tau and tau > 1:
            e = np.empty_like(x)
            _ewma_into(x, 1.0 / tau, e)
            skip = int(min(3 * tau, x.size // 2))
            v = float(np.mean(e[skip:] ** 2))
            c = v / white
            c_rob = _robust_colour(x, int(tau), r) if j >= COLOUR_CAP_MIN_SCALE else math.nan
            if math.isfinite(c_rob):  # slow motion in the window lifts c, not c_rob (eq. 7b)
                c = min(c, COLOUR_CAP * max(c_rob, 1.0))
            c_last = max(c, 1.0)
        sig[j] = math.sqrt(c_last * white)
    floor = s.bias_floor_dps * RAD_PER_DEG
    sig = np.sqrt(sig**2 + floor**2)
    return r, sig


def fft_size(rate_hz: float, s: RateFilterSettings) -> int:
    """Length of the line search's FFT: the power of 2 nearest above vib_window_s (128..16384)."""
    return 1 << max(7, min(14, int(math.ceil(math.log2(max(s.vib_window_s * rate_hz, 2.0))))))


def line_search_possible(rate_hz: float, s: RateFilterSettings) -> bool:
    """Lines are searched when enabled and vib_min_hz is below 0.9 x Nyquist."""
    return s.vib_lines > 0 and s.vib_min_hz < 0.45 * rate_hz


def _welch(x: FloatArray, n: int) -> FloatArray | None:
    hop = n // 2
    m = (x.size - n) // hop + 1
    if m < 4:
        return None
    win = np.hanning(n)
    idx = np.arange(n)[None, :] + hop * np.arange(m)[:, None]
    return (np.abs(np.fft.rfft((x - np.mean(x))[idx] * win, axis=1)) ** 2).mean(axis=0)


def _line_peaks(pw: FloatArray, kmin: int, n_fft: int, thresh: float, min_amp_rad_s: float,
                ref_psd: FloatArray | None = None) -> list[tuple[float, float, float, int]]:
    """The line criterion shared by the still window and the live search: every local maximum
    k >= kmin of the power spectrum ``pw`` (Hann, ``n_fft`` points) with a sine amplitude of
    at least ``min_amp_rad_s``, holding ``thresh`` x the reference noise spectrum (where
    given) and ``thresh`` x the median of its +-12-bin neighbourhood (+-2 bins left out).
    Returns (fractional bin by parabolic interpolation of log power, power / local median,
    amplitude rad/s, bin), in frequency order.  The cheap tests run on every bin at once; the
    neighbourhood median only on the few peaks that pass them."""
    nb = pw.shape[0]
    k = np.arange(kmin, nb - 2)
    k = k[(pw[k] > pw[k - 1]) & (pw[k] >= pw[k + 1])]
    amp = 4.0 * np.sqrt(pw[k] + pw[k - 1] + pw[k + 1]) / (n_fft * 1.22)  # sine amplitude, Hann
    keep = amp >= min_amp_rad_s
    if ref_psd is not None:
        keep &= pw[k] >= thresh * ref_psd[k]  # else a hump of the sensor's own noise spectrum, not a line
    found = []
    for kk, a_k in zip(k[keep].tolist(), amp[keep].tolist(), strict=True):
        lo = max(1, kk - 12)
        around = np.concatenate([pw[lo : max(lo, kk - 2)], pw[kk + 3 : min(nb, kk + 13)]])
        if around.size < 6:
            continue
        med = float(np.median(around))
        if med <= 0 or pw[kk] < thresh * med:
            continue
        la, lb, lc = (float(np.log(pw[i] + 1e-300)) for i in (kk - 1, kk, kk + 1))
        den = la - 2 * lb + lc
        off = 0.5 * (la - lc) / den if den != 0 else 0.0
        found.append((kk + min(max(off, -0.5), 0.5), float(pw[kk] / med), a_k, kk))
    return found


def still_lines(w: FloatArray, rate_hz: float, s: RateFilterSettings
                ) -> tuple[FloatArray, list[tuple[float, float, float]]]:
    """Vibration lines in a still window and the window with them removed.

    A line is a local maximum of the window's Welch spectrum (the line search's FFT size) at
    or above ``vib_min_hz`` holding ``vib_detect`` x the median of its +-12-bin neighbourhood
    and a sine amplitude of at least ``vib_min_dps``; its frequency is refined to the maximum
    of the window's own Fourier amplitude, and amplitude and phase are fitted by least
    squares.  Returns (cleaned window, [(f_hz, c, s)]) with (c, s) the line's phasor at the
    last sample: line(t) = Re{(c + j s) exp(j 2 pi f (t - t_last))}."""
    n = fft_size(rate_hz, s)
    pw = _welch(w, n)
    if pw is None:
        return w, []
    kmin = max(3, int(math.ceil(s.vib_min_hz * n / rate_hz)))
    found = [(amp, k) for _, _, amp, k in _line_peaks(pw, kmin, n, s.vib_detect, s.vib_min_dps * RAD_PER_DEG)]
    found.sort(reverse=True)
    t = np.arange(w.size, dtype=np.float64)
    x = w.copy()
    lines = []
    for _, k in found[: min(s.vib_lines, MAX_LINES)]:
        grid = (k + np.linspace(-1.5, 1.5, 61)) * rate_hz / n
        xc = x - x.mean()
        amps = [abs(np.dot(xc, np.exp(-2j * np.pi * f / rate_hz * t))) for f in grid]
        f = float(grid[int(np.argmax(amps))])
        ph = 2.0 * np.pi * f / rate_hz * t
        design = np.column_stack([np.cos(ph), np.sin(ph), np.ones_like(ph)])
        (a, b, _), *_ = np.linalg.lstsq(design, x, rcond=None)
        x = x - (a * np.cos(ph) + b * np.sin(ph))
        end = ph[-1]
        pc = complex(a, -b) * complex(math.cos(end), math.sin(end))
        lines.append((f, pc.real, pc.imag))
    return x, lines


def noise_psd(w: FloatArray, n: int) -> FloatArray | None:
    """Welch power spectrum (Hann, half overlap, the line search's scaling) of a still window,
    smoothed over 5 bins; None when the window holds fewer than 4 segments."""
    pw = _welch(w, n)
    if pw is None:
        return None
    return np.convolve(np.pad(pw, 2, mode="edge"), np.ones(5) / 5.0, mode="valid")


class LineSearch:
    """Finds vibration lines in the bias-compensated measurement z - b (a Hann-windowed FFT of
    the last ``n_fft`` samples every ``n_fft / 2`` samples) and hands them to the kernel's line
    trackers.  A line meets :func:`_line_peaks` with ``vib_detect`` (against the still window's
    noise spectrum too) in ``vib_confirm`` searches in a row within two bins; it is dropped
    after ``vib_drop`` searches in a row without a peak meeting ``vib_keep`` there."""

    def __init__(self, rate_hz: float, s: RateFilterSettings, r: float) -> None:
        self.fs = rate_hz
        self.s = s
        self.r = r
        n = fft_size(rate_hz, s)
        self.noise_psd: FloatArray | None = None
        self.n_fft = n
        self.hop = n // 2
        self.buf = np.zeros(n)  # a ring: the oldest sample at ``pos`` (see :meth:`window`)
        self.pos = 0
        self.count = 0
        self.win = np.hanning(n)
        self.kmin = max(3, int(math.ceil(s.vib_min_hz * n / rate_hz)))
        self.cand: list[tuple[float, int]] = []  # (bin, searches seen)
        self.miss = [0] * MAX_LINES
        self.bin = [0.0] * MAX_LINES

    def until_next(self) -> int:
        return self.hop - self.count % self.hop

    def push(self, v: FloatArray) -> bool:
        """Append samples (a value that is not finite as 0.0: :func:`~gyrod.estimators.ring_kernel.line_push`);
        True when a search is due (at most one per call: see until_next)."""
        m = v.shape[0]
        # into the ring (no shift of the whole window per sample: 128 kB at 1 kHz)
        self.pos = line_push(self.buf, np.require(v, np.float64, ("C", "W")), m, self.pos)
        self.count += m
        return self.count % self.hop == 0 and self.count >= self.n_fft

    def _peaks(self, thresh: float) -> list[tuple[float, float]]:
        """(fractional bin, power / local median) of every qualifying peak, strongest first."""
        x = self.window()
        pw = np.abs(np.fft.rfft((x - x.mean()) * self.win)) ** 2
        found = [(b, q) for b, q, _, _ in _line_peaks(pw, self.kmin, self.n_fft, thresh,
                                                        self.s.vib_min_dps * RAD_PER_DEG, self.noise_psd)]
        found.sort(key=lambda t: -t[1])
        return found

    def update(self, st: FloatArray) -> None:
        s = self.s
        keep = self._peaks(s.vib_keep)
        used: set[int] = set()
        # tracked lines: refresh their frequency or count a miss
        for li in range(MAX_LINES):
            o = S_L0 + li * LINE_LEN
            if st[o] == 0.0:
                continue
            match = next((i for i, (b, _) in enumerate(keep) if i not in used and abs(b - self.bin[li]) <= 2.0), None)
            if match is None:
                self.miss[li] += 1
                if self.miss[li] >= s.vib_drop:
                    st[o : o + LINE_LEN] = 0.0
                continue
            used.add(match)
            self.miss[li] = 0
            self.bin[li] = keep[match][0]
            th = 2.0 * math.pi * self.bin[li] / self.n_fft
            st[o + 1], st[o + 2] = math.cos(th), math.sin(th)
        # candidates: strong new peaks seen vib_confirm times in a row become lines
        strong = [(b, q) for i, (b, q) in enumerate(keep) if i not in used and q >= s.vib_detect]
        cand = []
        for b, _ in strong:
            seen = next((c for (cb, c) in self.cand if abs(cb - b) <= 2.0), 0) + 1
            cand.append((b, seen))
        self.cand = []
        for b, seen in cand:
            if seen < s.vib_confirm:
                self.cand.append((b, seen))
                continue
            free = next((li for li in range(min(s.vib_lines, MAX_LINES)) if st[S_L0 + li * LINE_LEN] == 0.0), None)
            if free is None:
                break
            self.start_line(st, free, b, 0.0, 0.0)
            st[S_L0 + free * LINE_LEN + 5] = st[S_L0 + free * LINE_LEN + 7] = 10.0 * self.r

    def start_line(self, st: FloatArray, li: int, bin_: float, c: float, sn: float) -> None:
        """Track a line in slot li from phasor (c, sn) at the last sample."""
        o = S_L0 + li * LINE_LEN
        th = 2.0 * math.pi * bin_ / self.n_fft
        st[o : o + LINE_LEN] = (1.0, math.cos(th), math.sin(th), c, sn, self.r, 0.0, self.r)
        self.bin[li] = bin_
        self.miss[li] = 0

    def window(self) -> FloatArray:
        """The last ``n_fft`` samples pushed, oldest first (a copy when the ring has wrapped)."""
        p = self.pos
        return self.buf if p == 0 else np.concatenate([self.buf[p:], self.buf[:p]])

    def get_state(self) -> dict[str, Any]:
        return {"buf": self.window().tolist(), "count": self.count, "cand": [list(c) for c in self.cand],
                "miss": list(self.miss), "bin": list(self.bin),
                "noise_psd": None if self.noise_psd is None else self.noise_psd.tolist()}

    def set_state(self, d: dict[str, Any]) -> None:
        buf = np.array(d["buf"], dtype=np.float64)
        if buf.shape != self.buf.shape:
            raise ValueError("line-search buffer has the wrong length")
        self.buf = buf
        self.pos = 0
        self.count = int(d["count"])
        self.cand = [(float(b), int(c)) for b, c in d["cand"]]
        self.miss = [int(m) for m in d["miss"]]
        self.bin = [float(b) for b in d["bin"]]
        self.noise_psd = None if d["noise_psd"] is None else np.array(d["noise_psd"], dtype=np.float64)

    def lines_hz(self, st: FloatArray) -> list[float]:
        return [self.bin[li] * self.fs / self.n_fft for li in range(MAX_LINES) if st[S_L0 + li * LINE_LEN] != 0.0]


class RateFilter:
    """One axis of ``ms-rate``.  Build with :func:`make_rate_filter`."""

    name = "ms-rate"
    has_rest_decision = True

    def __init__(self, still_window_rad_s: FloatArray, rate_hz: float, settings: RateFilterSettings) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        self.settings = settings
        self.rate_hz = float(rate_hz)
        self._st = np.zeros(STATE_LEN)
        self._lines: LineSearch | None = None
        self._par, b0, psd, lines = self._identify(still_window_rad_s)
        _rest_reset(self._st)
        self._st[S_B] = b0
        self._st[S_LAM] = settings.lam_min
        self._st[S_ABS] = math.sqrt(2.0 * self._par[P_R] / math.pi)
        if line_search_possible(self.rate_hz, settings):
            self._lines = LineSearch(self.rate_hz, settings, self._par[P_R])
            self._lines.noise_psd = psd
            for li, (f_hz, c, sn) in enumerate(lines[:MAX_LINES]):
                self._lines.start_line(self._st, li, f_hz * self._lines.n_fft / self.rate_hz, c, sn)

    def _identify(self, still_window_rad_s: FloatArray
                  ) -> tuple[FloatArray, float, FloatArray | None, list[tuple[float, float, float]]]:
        """The parameter vector (model), the window mean (the start-up bias), the noise power
        spectrum of the line search and the vibration lines of the window (Hz, phasor at its
        last sample): lines are removed from the window before R and the sigmas are measured,
        so vibration present from power-on is neither taken for noise nor erased."""
        w = np.asarray(still_window_rad_s, dtype=np.float64)
        w = w[np.isfinite(w)]
        if w.size < 16:
            raise ValueError("the still window needs at least 16 finite samples")
        s = self.settings
        fs = self.rate_hz
        lines: list[tuple[float, float, float]] = []
        psd = None
        if line_search_possible(fs, s):
            w, lines = still_lines(w, fs, s)
            psd = noise_psd(w, fft_size(fs, s))
        t = 1.0 / fs
        for name in ("vib_bw_hz",) if line_search_possible(fs, s) else ():
            v = getattr(s, name)  # ref_bandwidth_hz only scales q_ref: it may exceed Nyquist
            if not 0 < v < 0.5 * fs:
                raise ValueError(f"{name} = {v:g} Hz must be above 0 and below the Nyquist frequency {0.5 * fs:g} Hz "
                                 f"of a {fs:g} Hz stream")
        r, sig = _scale_sigmas(w, fs, s)
        # eq. 8d: a still sensor's noise is bounded; a window noisier than that is not the
        # noise model (the scale sigmas shrink with R in proportion: the window's colour stays)
        r_max = (s.still_noise_max_dps * RAD_PER_DEG) ** 2
        if r > r_max:
            sig = sig * math.sqrt(r_max / r)
            r = r_max
        # eq. 8e: a window that is not white noise between 0.05 and 0.2 s (the warm-up's colour
        # test) held motion: the model is kept (gain 1 in motion) but never declares rest
        colour = window_colour_index(w, fs)
        no_rest = bool(np.isfinite(colour[0]) and colour[0] > COLOUR_MAX)
        if no_rest:  # R from successive differences: the motion's variance is not the noise's
            r_white = 0.5 * float(np.mean(np.diff(w) ** 2))
            if 0 < r_white < r:
                sig = sig * math.sqrt(r_white / r)
                r = r_white
        p = np.zeros(PAR_LEN)
        p[P_T] = t
        p[P_R] = r
        p0 = np.zeros((NX, NX))
        if s.order not in (1, 2, 3):
            raise ValueError("order must be 1, 2 or 3")
        model = s.model
        if model == "band" and not s.band_hz < BAND_MAX_NYQUIST_FRACTION * 0.5 * fs:
            # the band process needs its corner well below Nyquist (a 2 Hz MAVLink stream
            # cannot carry 0-3 Hz motion): use the polynomial model there
            model = "poly"
        if model == "poly":
            p[P_ORDER] = s.order
            # bandwidth of the steady-state filter ~ (q / (R T))^(1 / (2 order))  (eq. 4)
            p[P_QREF] = r * t * (2.0 * math.pi * s.ref_bandwidth_hz) ** (2 * s.order)
            f, q1 = _model_matrices(s.order, t)
            q2 = np.zeros((NX, NX))
            # omega known to R; each derivative as poorly as differencing would give it
            for i in range(s.order):
                p0[i, i] = r * (4.0 / (t * t)) ** i
        elif model == "band":
            lo = s.level_order
            if lo not in (2, 3):
                raise ValueError("level_order must be 2 or 3")
            if not 1 <= s.band_order <= NX - lo:
                raise ValueError(f"band_order must be 1..{NX - lo} with level_order {lo}")
            if not 0 < s.band_hz < 0.5 * fs:
                raise ValueError(f"band_hz = {s.band_hz:g} Hz must be above 0 and below the Nyquist frequency "
                                 f"{0.5 * fs:g} Hz of a {fs:g} Hz stream")
            if not 0 < s.level_hz < 0.5 * fs:
                raise ValueError(f"level_hz = {s.level_hz:g} Hz must be above 0 and below the Nyquist frequency "
                                 f"{0.5 * fs:g} Hz of a {fs:g} Hz stream")
            p[P_ORDER] = s.band_order + lo
            p[P_NLEV] = lo
            p[P_QREF] = r  # lambda = log10 of the band process's signal-to-noise ratio
            f, q1, q2, s1 = _band_matrices(s.band_order, s.band_hz, s.level_hz, t, lo)
            # omega = y known to R; c absorbs the split, so omega is uncorrelated with s;
            # the level's derivatives as poorly as differencing would give them
            p0 = r * 10.0**s.start_lam * s1
            p0[0, :] = 0.0
            p0[:, 0] = 0.0
            p0[0, 0] = r
            for i in range(1, lo):
                p0[i, i] = r * (4.0 / (t * t)) ** i
        else:
            raise ValueError("model must be 'band' or 'poly'")
        p[P_F : P_F + NX * NX] = f.ravel()
        p[P_Q : P_Q + NX * NX] = q1.ravel()
        p[P_QL : P_QL + NX * NX] = q2.ravel()
        p[P_LMAX] = s.level_lam_max
        p[P_P0 : P_P0 + NX * NX] = p0.ravel()
        p[P_GB] = 1.0 - math.exp(-t / s.bias_tau_s)
        p[P_KON] = s.detect_k
        p[P_LAMMIN] = s.lam_min
        p[P_LAMMAX] = s.lam_max
        p[P_LAMENTRY] = s.lam_entry
        p[P_AF] = min(1.0, t / s.fuzzy_tau_s)
        p[P_UP] = s.up_dec_s * t
        p[P_DOWN] = s.down_dec_s * t
        p[P_GATE2] = s.gate_k**2
        p[P_RESTW] = s.rest_rate_dps * RAD_PER_DEG
        p[P_RESTK2] = s.rest_k
        p[P_HOLDN] = max(1.0, round(s.rest_hold_s * fs))
        p[P_SIG0 : P_SIG0 + N_SCALES] = sig
        p[P_KOFF] = s.quiet_k
        p[P_QUIETN] = round(s.quiet_hold_s * fs)
        p[P_QJMIN] = s.quiet_min_scale
        p[P_QTRIGMAX] = s.quiet_max_trigger
        p[P_QCLAMP] = s.quiet_clamp
        p[P_QLINE] = r * (2.0 * math.pi * s.vib_bw_hz / fs) ** 2
        mean_abs = math.sqrt(2.0 * r / math.pi)  # E|v| of the still window's noise
        p[P_ABSA] = min(1.0, t / s.loud_tau_s)
        p[P_ABSON] = -1.0 if no_rest else s.loud_on * mean_abs  # -1: always loud, rest never starts
        p[P_ABSOFF] = -1.0 if no_rest else s.loud_off * mean_abs
        p[P_PTN] = max(1.0, round(s.passthrough_s * fs))
        p[P_PTLAM] = s.lam_max - 0.5
        p[P_PTOFF] = s.lam_max - s.passthrough_exit_dec
        if no_rest:  # eq. 8e: pass-through from the first motion update on, for good: z - b
            p[P_PTN] = 1.0
            p[P_PTLAM] = p[P_PTOFF] = -NO_REST_LAM
        return p, float(np.mean(w)), psd, lines

    @property
    def r_current(self) -> float:
        """Measurement-noise variance R in force, (rad/s)^2."""
        return float(self._par[P_R])

    def process(self, z_rad_s: FloatArray, usable: BoolArray) -> AxisOutput:
        z = np.ascontiguousarray(z_rad_s, dtype=np.float64)
        u = np.ascontiguousarray(usable, dtype=np.bool_)  # the kernel also skips non-finite z
        n = z.shape[0]
        out = np.empty((6, n))  # one allocation for the six float outputs
        om = np.empty(n, np.bool_)
        vib = np.zeros(n)
        if self._lines is None:
            _run_block(z, u, self._st, self._par, out[0], out[1], out[2], out[3], out[4], om, out[5])
        else:
            i = 0
            while i < n:  # the line search runs at fixed sample counts: any block split gives the same output
                m = min(n - i, self._lines.until_next())
                j = i + m
                hz = self._lines.lines_hz(self._st)  # the line set changes only between chunks
                if hz:
                    vib[i:j] = hz[0]
                _run_block(z[i:j], u[i:j], self._st, self._par, out[0, i:j], out[1, i:j], out[2, i:j],
                           out[3, i:j], out[4, i:j], om[i:j], out[5, i:j])
                # the bias-compensated measurement: motion, lines and noise
                v = z[i:j] - out[1, i:j]
                if self._lines.push(np.where(u[i:j], v, 0.0)):  # unusable samples as 0.0
                    self._lines.update(self._st)
                i = j
        return AxisOutput(out[0], out[1], out[2], out[3], out[4], om, vib)

    def skip(self, n_missing: int) -> None:
        """Propagate across ``n_missing`` lost samples (predict only; rest stays rest)."""
        if n_missing <= 0:
            return
        n = int(n_missing)
        while n > 0:
            m = min(n, 65536)
            self.process(np.zeros(m), np.zeros(m, np.bool_))
            n -= m

    def restart(self) -> None:
        """Forget the dynamic state (motion decision, rate, covariance, scale memory, line
        phasors), keep the model and the tracked bias: after a long gap or a saved state."""
        b = self._st[S_B]
        lines = self._st[S_L0 : S_L0 + MAX_LINES * LINE_LEN].copy()
        _rest_reset(self._st)
        self._st[S_B] = b
        self._st[S_LAM] = self.settings.lam_min
        for li in range(MAX_LINES):  # keep the line frequencies, forget their phase
            o = li * LINE_LEN
            if lines[o] != 0.0:
                lines[o + 3 : o + 5] = 0.0
                lines[o + 5] = lines[o + 7] = 10.0 * self._par[P_R]
                lines[o + 6] = 0.0
        self._st[S_L0 : S_L0 + MAX_LINES * LINE_LEN] = lines

    def fit(self, still_window_rad_s: FloatArray) -> dict[str, Any]:
        """Identify R, the scale sigmas and the noise spectrum from a new still window (no
        state touched; lines found in it are not started: the live line search owns them)."""
        par, _, psd, _ = self._identify(still_window_rad_s)
        return {"par": par.tolist(), "noise_psd": None if psd is None else psd.tolist()}

    def swap(self, model: Any) -> None:
        """Put a model from :meth:`fit` in force.  The bias and rate states carry on, so the
        output does not jump (the bias keeps its tracked value; it follows through eq. 5)."""
        par = np.array(model["par"], dtype=np.float64)
        if par.shape != (PAR_LEN,):
            raise ValueError("model has the wrong length")
        self._par = par
        if self._lines is not None:
            psd = model.get("noise_psd")
            self._lines.noise_psd = None if psd is None else np.array(psd, dtype=np.float64)
            self._lines.r = float(par[P_R])

    def refit(self, still_window_rad_s: FloatArray) -> None:
        """``swap(fit(window))``."""
        self.swap(self.fit(still_window_rad_s))

    @property
    def bias_rad_s(self) -> float:
        """The bias in force (tracked at rest, frozen in motion), rad/s."""
        return float(self._st[S_B])

    def rebias(self, bias_rad_s: float) -> float:
        """A verified still stretch's mean is the bias now (a saved state across a power
        cycle: a turn-on bias shift that the filter would otherwise take for a turn for good,
        since it tracks the bias only at rest).  Where it moved by more than ``rest_rate_dps``
        the dynamic state restarts, at rest (:meth:`restart`), if the filter is at rest (its
        scales' memory was of the old bias) or in a motion that the shift explains (rate
        estimate within ``rest_rate_dps`` of the shift); a motion that began after the
        stretch, before this call, goes on.
        Returns the change, rad/s."""
        change = float(bias_rad_s) - float(self._st[S_B])
        self._st[S_B] = float(bias_rad_s)
        restw = self._par[P_RESTW]
        if abs(change) > restw and (self._st[S_MODE] == 0.0 or abs(float(self._st[S_X]) - change) < restw):
            self.restart()
        return change

    def kernel_arrays(self) -> tuple[FloatArray, FloatArray, LineSearch | None]:
        """The state vector, the parameter vector and the line search (None when there is
        none) that :meth:`process` hands the filter kernel: for a caller that runs the same
        kernel on them in place (the pipeline's compiled steady state,
        :mod:`gyrod.hotpath.active_kernel`).  Read them again after :meth:`swap` (new
        parameters) or :meth:`set_state` (all three new)."""
        return self._st, self._par, self._lines

    @property
    def lines_hz(self) -> list[float]:
        """Frequencies of the vibration lines tracked now (Hz)."""
        return [] if self._lines is None else self._lines.lines_hz(self._st)

    def get_state(self) -> dict[str, Any]:
        return {"name": self.name, "rate_hz": self.rate_hz, "settings": asdict(self.settings),
                "par": self._par.tolist(), "state": self._st.tolist(),
                "lines": None if self._lines is None else self._lines.get_state()}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> RateFilter:
        """A filter restored from :meth:`get_state` without identifying anything (a saved state
        at start-up); ValueError / KeyError / TypeError for a state that does not fit."""
        if not isinstance(state, dict):
            raise TypeError("an ms-rate state is a JSON object")
        self = cls.__new__(cls)
        self._lines = None
        self.set_state(state)
        return self

    def set_state(self, state: dict[str, Any]) -> None:
        if state.get("name") != self.name:
            raise ValueError(f"state of {state.get('name')!r} cannot load into {self.name!r}")
        if not isinstance(state.get("settings"), dict):
            raise TypeError("the settings of an ms-rate state are an object")
        par = np.array(state["par"], dtype=np.float64)
        st = np.array(state["state"], dtype=np.float64)
        if par.shape != (PAR_LEN,) or st.shape != (STATE_LEN,):
            raise ValueError("state arrays have the wrong length")
        if not (np.isfinite(par).all() and np.isfinite(st).all()):
            raise ValueError("an ms-rate state holds only finite numbers")
        if not (1 <= par[P_ORDER] <= NX and 0 <= par[P_NLEV] <= par[P_ORDER]):  # the kernel loops on them
            raise ValueError("the model order of the ms-rate state is out of range")
        lines = state.get("lines")
        if lines is not None and not isinstance(lines, dict):
            raise TypeError("the line search of an ms-rate state is an object")
        self._par = par
        self._st = st
        self.rate_hz = float(state["rate_hz"])
        self.settings = RateFilterSettings(**state["settings"])
        self._lines = None
        if state.get("lines") is not None:
            self._lines = LineSearch(self.rate_hz, self.settings, float(par[P_R]))
            self._lines.set_state(state["lines"])


def make_rate_filter(still_window_rad_s: FloatArray, rate_hz: float, **settings: Any) -> RateFilter:
    """Factory of ``ms-rate`` (``AxisMethod``); ``settings`` are :class:`RateFilterSettings` fields."""
    return RateFilter(still_window_rad_s, rate_hz, RateFilterSettings(**settings))
