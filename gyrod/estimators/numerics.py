"""The few numerical routines the vehicle needs from outside numpy, written on numpy alone.

scipy costs the daemon about 30 MB (``scipy.linalg``, ``scipy.special``) to 80 MB
(``scipy.signal``) of resident memory and up to a second of start-up; the vehicle path uses
four of its routines, each on matrices of at most 16 x 16, once per identification.  These
are their numpy versions, each checked against scipy in ``tests/test_numerics.py`` (to
~1e-12 relative or better):

* :func:`butter_analog_den` -- ``scipy.signal.butter(m, wc, analog=True)[1]``, in closed form;
* :func:`solve_continuous_lyapunov` -- ``scipy.linalg.solve_continuous_lyapunov``, by one
  Kronecker-product solve (fine up to ~20 x 20);
* :func:`expm` -- ``scipy.linalg.expm``, by balancing, then scaling and squaring of the
  degree-13 Pade approximant (Higham 2005, "The scaling and squaring method for the matrix
  exponential revisited", SIAM J. Matrix Anal. Appl. 26(4));
* :func:`chi2_sf` -- ``scipy.special.chdtrc`` for an integer number of degrees of freedom, by
  the finite series of the regularised upper incomplete gamma function.

Pure functions of their arguments; no state.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatMatrix = npt.NDArray[np.float64]

#: coefficients b_0..b_13 of the degree-13 Pade approximant of exp (Higham 2005, eq. 10.33)
_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
           129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
           40840800.0, 960960.0, 16380.0, 182.0, 1.0)
#: largest 1-norm for which the degree-13 approximant is accurate to double precision (ibid.)
_THETA13 = 5.371920351148152


def butter_analog_den(order: int, wc_rad_s: float) -> FloatMatrix:
    """Denominator ``[1, a_1, ..., a_m]`` (descending powers of s) of the analog Butterworth
    low-pass of order ``m`` and corner ``wc_rad_s`` (rad/s): a_k = c_k wc^k with
    c_k = prod_{i=1..k} cos((i - 1) g) / sin(i g), g = pi / (2 m), the product form of the
    Butterworth polynomial's coefficients.  Same as ``scipy.signal.butter(m, wc,
    analog=True)[1]`` (which multiplies out the poles)."""
    if order < 1:
        raise ValueError("Butterworth order must be at least 1")
    if not wc_rad_s > 0:
        raise ValueError("Butterworth corner must be positive")
    g = math.pi / (2.0 * order)
    a = np.empty(order + 1)
    a[0] = c = 1.0
    for k in range(1, order + 1):
        c *= math.cos((k - 1) * g) / math.sin(k * g)
        a[k] = c * wc_rad_s**k
    return a


def solve_continuous_lyapunov(a: npt.ArrayLike, q: npt.ArrayLike) -> FloatMatrix:
    """X with A X + X A^T = Q (real A, Q; n x n), by solving the n^2 x n^2 Kronecker system
    (I (x) A + A (x) I) vec X = vec Q.  Same contract as
    ``scipy.linalg.solve_continuous_lyapunov(a, q)``; LinAlgError when A and -A share an
    eigenvalue (no unique solution)."""
    am = np.asarray(a, dtype=np.float64)
    qm = np.asarray(q, dtype=np.float64)
    n = am.shape[0]
    if am.shape != (n, n) or qm.shape != (n, n):
        raise ValueError("A and Q must be square and of the same size")
    eye = np.eye(n)
    k = np.kron(am, eye) + np.kron(eye, am)  # row-major vec: vec(A X) = (A (x) I) vec X
    x = np.asarray(np.linalg.solve(k, qm.reshape(-1)).reshape(n, n), dtype=np.float64)
    return x


def balance(a: npt.ArrayLike) -> tuple[FloatMatrix, FloatMatrix]:
    """Diagonal balancing of a square matrix (Parlett and Reinsch; LAPACK ``gebal`` without
    permutations): returns (B, d) with B = D^-1 A D, D = diag(d), d powers of 2 (so B is
    exact), chosen so that each row and column of B have about the same off-diagonal
    1-norm.  B has the eigenvalues of A and, for a graded matrix, a far smaller norm."""
    b = np.array(a, dtype=np.float64)
    n = b.shape[0]
    d = np.ones(n)
    done = False
    while not done:
        done = True
        for i in range(n):
            c = float(np.sum(np.abs(b[:, i]))) - abs(b[i, i])
            r = float(np.sum(np.abs(b[i, :]))) - abs(b[i, i])
            if c == 0.0 or r == 0.0:
                continue
            total = c + r
            f = 1.0
            while c < r / 2.0:
                f, c = f * 2.0, c * 4.0
            while c > r * 2.0:
                f, c = f / 2.0, c / 4.0
            if (c + r) / f < 0.95 * total:
                done = False
                d[i] *= f
                b[i, :] /= f
                b[:, i] *= f
    return b, d


def expm(a: npt.ArrayLike) -> FloatMatrix:
    """The matrix exponential e^A of a real square matrix.  A is balanced first
    (:func:`balance`, e^A = D e^B D^-1: the companion matrices of a high-order band model
    have entries from 1 to wc^m and would otherwise lose digits to over-scaling), B is scaled
    by 2^-s so that its 1-norm is at most theta_13, the degree-13 Pade approximant
    r(B / 2^s) = (V - U)^-1 (V + U) is formed and squared s times.  Agrees with
    ``scipy.linalg.expm`` to ~1e-13 relative in the norm on the matrices the ms-rate model
    discretises (``tests/test_numerics.py``)."""
    am = np.asarray(a, dtype=np.float64)
    n = am.shape[0]
    if am.shape != (n, n):
        raise ValueError("expm needs a square matrix")
    if not np.isfinite(am).all():
        raise ValueError("expm needs a finite matrix")
    bm, d = balance(am)
    return _expm_pade13(bm) * d[:, None] / d[None, :]


def _expm_pade13(am: FloatMatrix) -> FloatMatrix:
    n = am.shape[0]
    norm = float(np.max(np.sum(np.abs(am), axis=0))) if n else 0.0
    s = max(0, int(math.ceil(math.log2(norm / _THETA13)))) if norm > _THETA13 else 0
    x = am / 2.0**s
    b = _PADE13
    eye = np.eye(n)
    x2 = x @ x
    x4 = x2 @ x2
    x6 = x4 @ x2
    u = x @ (x6 @ (b[13] * x6 + b[11] * x4 + b[9] * x2) + b[7] * x6 + b[5] * x4 + b[3] * x2 + b[1] * eye)
    v = x6 @ (b[12] * x6 + b[10] * x4 + b[8] * x2) + b[6] * x6 + b[4] * x4 + b[2] * x2 + b[0] * eye
    r = np.linalg.solve(v - u, v + u)
    for _ in range(s):
        r = r @ r
    return np.asarray(r)


def chi2_sf(dof: int, x: float) -> float:
    """P(X > x) for X chi-square with ``dof`` (a positive integer) degrees of freedom:
    Q(dof / 2, x / 2), the regularised upper incomplete gamma function, by its finite series
    (h = x / 2): even dof = 2m: e^-h sum_{i<m} h^i / i!; odd dof = 2m + 1:
    erfc(sqrt h) + e^-h sum_{i=1..m} h^(i - 1/2) / Gamma(i + 1/2).  Each term is formed as
    exp of its logarithm, so a tail down to ~1e-300 keeps its relative accuracy (~1e-13).
    Same values as ``scipy.special.chdtrc(dof, x)``; 1 for x <= 0."""
    k = int(dof)
    if k != dof or k < 1:
        raise ValueError(f"chi2_sf needs a positive integer number of degrees of freedom, got {dof!r}")
    if math.isnan(x):
        return math.nan
    if x <= 0.0:
        return 1.0
    if math.isinf(x):
        return 0.0
    h = 0.5 * x
    lh = math.log(h)
    if k % 2 == 0:
        return math.fsum(math.exp(-h + i * lh - math.lgamma(i + 1.0)) for i in range(k // 2))
    terms = [math.erfc(math.sqrt(h))]
    terms += [math.exp(-h + (i - 0.5) * lh - math.lgamma(i + 0.5)) for i in range(1, k // 2 + 1)]
    return math.fsum(terms)
