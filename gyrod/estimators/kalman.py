"""The compiled hot loop: the paper's block-diagonal Kalman filter (eq. 2-8) with the
fuzzy controller of Table 2, one axis, a block of samples per call.

State order (eq. 2): X = [D1(k+1), D1(k), D2(k+1), D2(k), ..., A4(k+1), A4(k)]; ``nb``
bands (5 for the multiscale model, 1 for ``ar-skf``).  Phi is block-diagonal with
companion blocks [[a1_i, a2_i], [1, 0]]; Gamma Q Gamma^T puts q_i on entry (2i, 2i);
H = [1 0 1 0 ... 1 0].  Per sample k:

    predict  X- = Phi X;   P- = Phi P Phi^T + Gamma Q Gamma^T                 (eq. 4, 5)
    fuzzy    alpha_k from the innovation window (see below)                  (Table 2)
    gain     S = H P- H^T + R_k;  K = P- H^T / S                             (eq. 6)
    update   X = X- + K (z - H X-);  P = (I - K H) P-                        (eq. 7, 8)
    output   H X   (the filtered, mean-removed rate)

R_k is ``alpha_k R0`` (``AlphaMode.NOMINAL``), ``alpha_k R_(k-1)`` clamped to
[R0/1e3, R0*1e3] (``CUMULATIVE``), or R0 (``FIXED``, alpha = 1: the plain KF).

Fuzzy inputs (the paper leaves units open; gyrod's choice, documented in
``docs/paper-reproduction.md``): over the last W innovations y and their theoretical
variances S,

    m = |mean(y)| / sqrt(mean(S))             (mean, in theoretical standard deviations)
    d = (mean(S) - var(y)) / mean(S)          (theoretical minus actual variance, relative)

Memberships are triangles on the paper's universes, clipped at the ends (shoulders):
m on {0, 0.5, 2} -> Z, PS, PB; d on {-3, 0, 3} -> N, Z, P; rule strength = min of the two
memberships; alpha = sum(w * c) / sum(w) with c the output centres {0.8, 0.98, 1, 1.02, 1.2}
(weighted average of the rule consequents).  Until the window holds W innovations
alpha = 1.  alpha_k uses innovations up to k-1 only (causal).

The filter state is explicit numpy arrays (:class:`KalmanState`); a call continues
exactly where the last one stopped, so any split of a record into blocks gives the
same output to the bit.
"""

from __future__ import annotations

import enum

import numpy as np
import numpy.typing as npt

from gyrod.estimators.jit import njit

FloatArray = npt.NDArray[np.float64]

# Table 2 output centres, indexed NB, NS, Z, PS, PB
ALPHA_CENTRES = np.array([0.8, 0.98, 1.0, 1.02, 1.2])
# Table 2 rules: RULES[variance-difference set (N, Z, P)][mean set (Z, PS, PB)] -> output index
RULES = np.array([[0, 1, 2], [2, 3, 4], [3, 3, 4]], dtype=np.int64)
MEAN_UNIVERSE = np.array([0.0, 0.5, 2.0])
VARDIFF_UNIVERSE = np.array([-3.0, 0.0, 3.0])
R_CLAMP = 1e3


class AlphaMode(enum.IntEnum):
    """How the fuzzy weight alpha scales R (the paper leaves it open)."""

    FIXED = 0  # alpha = 1: plain Kalman filter
    NOMINAL = 1  # R_k = alpha_k * R0
    CUMULATIVE = 2  # R_k = alpha_k * R_(k-1), clamped to [R0/1e3, R0*1e3]


# integer state slots
I_POS, I_COUNT, I_CLAMP_HITS = 0, 1, 2
# float state slots
F_R, F_SUM_Y, F_SUM_Y2, F_SUM_S = 0, 1, 2, 3


@njit(cache=True, inline="always")
def _tri3(v: float, u: FloatArray, out: FloatArray) -> None:
    """Memberships of v in three triangular sets centred on u[0] < u[1] < u[2],
    shoulders beyond the ends."""
    if v <= u[0]:
        out[0], out[1], out[2] = 1.0, 0.0, 0.0
    elif v < u[1]:
        f = (v - u[0]) / (u[1] - u[0])
        out[0], out[1], out[2] = 1.0 - f, f, 0.0
    elif v < u[2]:
        f = (v - u[1]) / (u[2] - u[1])
        out[0], out[1], out[2] = 0.0, 1.0 - f, f
    else:
        out[0], out[1], out[2] = 0.0, 0.0, 1.0


@njit(cache=True)
def fuzzy_alpha(m: float, d: float) -> float:
    """Table 2: alpha from the normalised innovation mean m and variance difference d."""
    mu_m = np.empty(3)
    mu_d = np.empty(3)
    _tri3(m, MEAN_UNIVERSE, mu_m)
    _tri3(d, VARDIFF_UNIVERSE, mu_d)
    num = 0.0
    den = 0.0
    for i in range(3):
        for j in range(3):
            w = min(mu_d[i], mu_m[j])
            num += w * ALPHA_CENTRES[RULES[i, j]]
            den += w
    return num / den if den > 0.0 else 1.0


@njit(cache=True, inline="always")
def _predict(x: FloatArray, p: FloatArray, a1: FloatArray, a2: FloatArray, q: FloatArray) -> None:
    nb = a1.shape[0]
    n = 2 * nb
    for i in range(nb):
        x0 = x[2 * i]
        x[2 * i] = a1[i] * x0 + a2[i] * x[2 * i + 1]
        x[2 * i + 1] = x0
    # rows: M = Phi P
    for i in range(nb):
        for c in range(n):
            r0 = p[2 * i, c]
            p[2 * i, c] = a1[i] * r0 + a2[i] * p[2 * i + 1, c]
            p[2 * i + 1, c] = r0
    # columns: P- = M Phi^T
    for j in range(nb):
        for r in range(n):
            c0 = p[r, 2 * j]
            p[r, 2 * j] = a1[j] * c0 + a2[j] * p[r, 2 * j + 1]
            p[r, 2 * j + 1] = c0
    for i in range(nb):
        p[2 * i, 2 * i] += q[i]


@njit(cache=True)
def predict_n(x: FloatArray, p: FloatArray, a1: FloatArray, a2: FloatArray, q: FloatArray, n: int) -> None:
    """Propagate the state across ``n`` missing samples (no measurement)."""
    for _ in range(n):
        _predict(x, p, a1, a2, q)


@njit(cache=True)
def run_block(
    z: FloatArray,
    usable: npt.NDArray[np.bool_],
    a1: FloatArray,
    a2: FloatArray,
    q: FloatArray,
    r0: float,
    mode: int,
    x: FloatArray,
    p: FloatArray,
    win_y: FloatArray,
    win_s: FloatArray,
    ist: npt.NDArray[np.int64],
    fst: FloatArray,
    out_rate: FloatArray,
    out_alpha: FloatArray,
    out_innov: FloatArray,
    out_s: FloatArray,
) -> None:
    """Filter ``z`` (mean-removed measurements) in place of the state arrays.

    ``x``, ``p``, ``win_y``, ``win_s``, ``ist``, ``fst`` are the state (see
    :class:`KalmanState`); outputs are written to the ``out_*`` arrays.  A sample with
    ``usable`` False is predicted across: output H X-, innovation and S NaN, alpha the
    last one used.
    """
    nb = a1.shape[0]
    n = 2 * nb
    w = win_y.shape[0]
    ph = np.empty(n)
    alpha = 1.0
    for k in range(z.shape[0]):
        _predict(x, p, a1, a2, q)
        if not usable[k]:
            hx = 0.0
            for i in range(nb):
                hx += x[2 * i]
            out_rate[k] = hx
            out_alpha[k] = alpha
            out_innov[k] = np.nan
            out_s[k] = np.nan
            continue
        # fuzzy weight from the past window (causal)
        alpha = 1.0
        if mode != 0 and ist[I_COUNT] >= w:
            mean_s = fst[F_SUM_S] / w
            mean_y = fst[F_SUM_Y] / w
            var_y = fst[F_SUM_Y2] / w - mean_y * mean_y
            if mean_s > 0.0:
                alpha = fuzzy_alpha(abs(mean_y) / np.sqrt(mean_s), (mean_s - var_y) / mean_s)
        if mode == 2:
            r = alpha * fst[F_R]
            if r > r0 * R_CLAMP:
                r = r0 * R_CLAMP
                ist[I_CLAMP_HITS] += 1
            elif r < r0 / R_CLAMP:
                r = r0 / R_CLAMP
                ist[I_CLAMP_HITS] += 1
            fst[F_R] = r
        else:
            r = alpha * r0
        # gain (eq. 6): ph = P- H^T, s = H P- H^T + R
        s = r
        hx = 0.0
        for row in range(n):
            acc = 0.0
            for j in range(nb):
                acc += p[row, 2 * j]
            ph[row] = acc
        for i in range(nb):
            s += ph[2 * i]
            hx += x[2 * i]
        y = z[k] - hx
        # update (eq. 7, 8): X += K y, P -= K (H P-) with K = ph / s
        hx = 0.0
        for row in range(n):
            x[row] += ph[row] * y / s
        for row in range(n):
            kr = ph[row] / s
            for c in range(n):
                p[row, c] -= kr * ph[c]
        for i in range(nb):
            hx += x[2 * i]
        out_rate[k] = hx
        out_alpha[k] = alpha
        out_innov[k] = y
        out_s[k] = s
        # innovation window (ring buffer with running sums)
        pos = ist[I_POS]
        if ist[I_COUNT] >= w:
            old_y = win_y[pos]
            fst[F_SUM_Y] -= old_y
            fst[F_SUM_Y2] -= old_y * old_y
            fst[F_SUM_S] -= win_s[pos]
        else:
            ist[I_COUNT] += 1
        win_y[pos] = y
        win_s[pos] = s
        fst[F_SUM_Y] += y
        fst[F_SUM_Y2] += y * y
        fst[F_SUM_S] += s
        ist[I_POS] = (pos + 1) % w
