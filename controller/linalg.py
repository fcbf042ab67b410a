"""The laws' linear algebra on CasADi SX: solves, factorisations, damped inverses, eigenvalues, conditions.

Every helper builds an expression graph of scalar operations (unrolled loops, no ``ca.solve`` / ``ca.inv``), so
the laws' generated C is straight-line code. Why unrolled: casadi's ca.solve on SX factorises by (modified)
Gram-Schmidt QR, and ca.inv expands cofactors; with the m0-sized RNS matrices (entries ~1e4..1e8) either loses
3-5 digits (measured: pinv(M_Al) to ~4e-12 for cond(M_Al) ~ 34). The unrolled Cholesky / Householder versions
here are backward stable (pinv to ~1e-15). SX has no eigenvalue solver: the eigenvalues of a symmetric matrix
come from a fixed number of unrolled Jacobi sweeps.

* SPD and triangular solves: ``chol_solve``, ``cholesky``, ``tri_solve``, ``chol_solve_fast``,
  ``back_substitute`` (upper triangular);
* Householder QR: ``householder_qr``, ``qr_solve``, ``qr_solve_vec``, ``pinv_wide`` (A^+ of a wide matrix);
* products and damped inverses: ``gram`` (Y^T Y), ``trace_scale``, ``damped_right_inverse``, ``blkdiag2``;
* eigenvalues and conditions: ``sym_eig_jacobi``, ``cond_spd``, ``damping_spd`` (the damping rule of the
  spatial laws), ``far_from_singular`` (a cheap proof that its factor is 0), the first versions
  ``sym_eig_jacobi_trig``, ``cond_spd_trig`` (kept for the expanded laws);
* 2x2 in closed form (the planar laws): ``eig_spd2``, ``cond_spd2``, ``inv2``, ``damping_spd2``,
  ``damped_inv2``.

The damping rule (docs/conventions.md, "Damped inverses"): a matrix A that loses rank at a singular configuration
is inverted as (A + lambda^2 I)^-1 with lambda^2 = lam_max a_max (1 - (s / threshold)^2) for s = a_min / a_max <
threshold, else exactly 0, so that away from singularities the result is the undamped one bit for bit.

The helpers are the laws' own: the planar laws (``laws.py``, ``flex.py``) and the spatial ones (``spatial.py``)
import them from here; their expressions (and so the generated C) are the ones the laws had inline.
"""
from __future__ import annotations

import casadi as ca

COND_MAX = 1.0e16       # the condition number reported for a (numerically) singular matrix
JACOBI_SWEEPS = 8       # default number of Jacobi sweeps


# --------------------------------------------------------------------------- SPD and triangular solves

def _entries(A):
    """The entries of A as a list of rows (SX elements), for the unrolled algorithms."""
    return [[A[i, j] for j in range(A.shape[1])] for i in range(A.shape[0])]


def chol_solve(A, B):
    """X = A^-1 B for a symmetric positive definite A (unrolled Cholesky, no pivoting needed)."""
    n = A.shape[0]
    a = _entries(A)
    L = [[0] * n for _ in range(n)]
    for j in range(n):
        d = a[j][j] - sum(L[j][k] * L[j][k] for k in range(j))
        L[j][j] = ca.sqrt(d)
        for i in range(j + 1, n):
            L[i][j] = (a[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    cols = []
    for c in range(B.shape[1]):
        y = [0] * n
        for i in range(n):                      # L y = b
            y[i] = (B[i, c] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
        x = [0] * n
        for i in reversed(range(n)):            # L^T x = y
            x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


def cholesky(A):
    """The lower-triangular L of A = L L^T (symmetric positive definite A; unrolled)."""
    n = A.shape[0]
    L = [[0] * n for _ in range(n)]
    for j in range(n):
        L[j][j] = ca.sqrt(A[j, j] - sum(L[j][k] * L[j][k] for k in range(j)))
        inv = 1 / L[j][j]
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) * inv
    return ca.vertcat(*[ca.horzcat(*row) for row in L])


def tri_solve(L, B, transpose=False):
    """L^-1 B (forward substitution) or, with ``transpose``, L^-T B, for a lower-triangular L."""
    n = L.shape[0]
    cols = []
    for c in range(B.shape[1]):
        x = [0] * n
        for i in (reversed(range(n)) if transpose else range(n)):
            if transpose:
                x[i] = (B[i, c] - sum(L[k, i] * x[k] for k in range(i + 1, n))) / L[i, i]
            else:
                x[i] = (B[i, c] - sum(L[i, k] * x[k] for k in range(i))) / L[i, i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


def chol_solve_fast(A, B):
    """``chol_solve`` with the reciprocals of L's diagonal computed once (multiplications in the solves)."""
    L = cholesky(A)
    n = A.shape[0]
    inv = [1 / L[i, i] for i in range(n)]
    cols = []
    for c in range(B.shape[1]):
        y = [0] * n
        for i in range(n):
            y[i] = (B[i, c] - sum(L[i, k] * y[k] for k in range(i))) * inv[i]
        x = [0] * n
        for i in reversed(range(n)):
            x[i] = (y[i] - sum(L[k, i] * x[k] for k in range(i + 1, n))) * inv[i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


def back_substitute(R, B, transpose=False):
    """X = R^-1 B (R upper triangular) or, with ``transpose``, X = R^-T B."""
    n = R.shape[0]
    cols = []
    for c in range(B.shape[1]):
        x = [0] * n
        order = range(n) if transpose else reversed(range(n))
        for i in order:
            if transpose:
                x[i] = (B[i, c] - sum(R[k, i] * x[k] for k in range(i))) / R[i, i]
            else:
                x[i] = (B[i, c] - sum(R[i, k] * x[k] for k in range(i + 1, n))) / R[i, i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


# --------------------------------------------------------------------------- Householder QR

def householder_qr(A):
    """Thin QR of a tall (m >= n) matrix by Householder reflections: (Q (m x n), R (n x n) upper)."""
    m, n = A.shape
    a = _entries(A)
    vs = []
    for k in range(n):
        x = [a[i][k] for i in range(k, m)]
        norm = ca.sqrt(sum(xi * xi for xi in x))
        alpha = -ca.if_else(x[0] >= 0, 1, -1) * norm
        v = [x[0] - alpha] + x[1:]
        vtv = ca.fmax(sum(vi * vi for vi in v), 1e-300)
        for j in range(k, n):
            f = 2 * sum(v[i - k] * a[i][j] for i in range(k, m)) / vtv
            for i in range(k, m):
                a[i][j] = a[i][j] - f * v[i - k]
        vs.append((v, vtv))
    R = ca.vertcat(*[ca.horzcat(*[a[i][j] if j >= i else 0 for j in range(n)]) for i in range(n)])
    q = [[1 if i == j else 0 for j in range(n)] for i in range(m)]     # Q = H_0 ... H_{n-1} [I; 0]
    for k in reversed(range(n)):
        v, vtv = vs[k]
        for j in range(n):
            f = 2 * sum(v[i - k] * q[i][j] for i in range(k, m)) / vtv
            for i in range(k, m):
                q[i][j] = q[i][j] - f * v[i - k]
    Q = ca.vertcat(*[ca.horzcat(*q[i]) for i in range(m)])
    return Q, R


def qr_solve(A, B):
    """X = A^-1 B for a square A (Householder QR)."""
    Q, R = householder_qr(A)
    return back_substitute(R, Q.T @ B)


def qr_solve_vec(A, b):
    """x = A^-1 b for a square A by Householder QR, the reflections applied to b (Q not formed)."""
    n = A.shape[0]
    a = _entries(A)
    y = [b[i] for i in range(n)]
    for k in range(n):
        x = [a[i][k] for i in range(k, n)]
        norm = ca.sqrt(sum(xi * xi for xi in x))
        alpha = -ca.if_else(x[0] >= 0, 1, -1) * norm
        v = [x[0] - alpha] + x[1:]
        beta = 2 / ca.fmax(sum(vi * vi for vi in v), 1e-300)
        for j in range(k + 1, n):
            f = beta * sum(v[i - k] * a[i][j] for i in range(k, n))
            for i in range(k, n):
                a[i][j] = a[i][j] - f * v[i - k]
        a[k][k] = alpha
        f = beta * sum(v[i - k] * y[i] for i in range(k, n))
        for i in range(k, n):
            y[i] = y[i] - f * v[i - k]
    xs = [0] * n
    for i in reversed(range(n)):
        xs[i] = (y[i] - sum(a[i][k] * xs[k] for k in range(i + 1, n))) / a[i][i]
    return ca.vertcat(*xs)


def pinv_wide(A):
    """(A^+, Q): the pseudoinverse A^T (A A^T)^-1 of a wide full-row-rank A via A^T = Q R, A^+ = Q R^-T,
    and Q, whose columns span the row space of A (I - A^+ A = I - Q Q^T)."""
    Q, R = householder_qr(A.T)
    return Q @ back_substitute(R, ca.SX.eye(R.shape[0]), transpose=True), Q


# --------------------------------------------------------------------------- products, damped inverses

def gram(Y):
    """Y^T Y, symmetric by construction (the upper triangle computed)."""
    m = Y.shape[1]
    G = [[0] * m for _ in range(m)]
    for i in range(m):
        for j in range(i, m):
            G[i][j] = G[j][i] = ca.dot(Y[:, i], Y[:, j])
    return ca.vertcat(*[ca.horzcat(*row) for row in G])


def trace_scale(A):
    """trace(A) / n: the scale of a damping added to A (between lambda_max / n and lambda_max)."""
    return sum(A[i, i] for i in range(A.shape[0])) / A.shape[0]


def damped_right_inverse(A, B, lam2):
    """A^T (A A^T + lam2 I)^-1 B: the damped least-squares solution of A X = B (any shape, lam2 > 0)."""
    return A.T @ chol_solve_fast(A @ A.T + lam2 * ca.DM.eye(A.shape[0]), B)


def blkdiag2(R):
    """diag(R, R): the 6x6 block-diagonal of a 3x3 R (e.g. R6 = diag(R, R) rotating a spatial vector)."""
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(R, Z), ca.horzcat(Z, R))


# --------------------------------------------------------------------------- eigenvalues, conditions

def _round_robin(n):
    """A parallel (round-robin) ordering of the n (n - 1) / 2 pairs: n - 1 rounds of disjoint pairs (n even;
    odd n gets a dummy). Rotations within a round are independent, which shortens the generated code's
    dependency chains; it converges like the cyclic ordering (tested)."""
    m = n + (n % 2)
    players, out = list(range(m)), []
    for _ in range(m - 1):
        out += [tuple(sorted((players[i], players[m - 1 - i]))) for i in range(m // 2)]
        players = [players[0], players[-1]] + players[1:-1]
    return [(p, q) for p, q in out if q < n]


def sym_eig_jacobi(A, sweeps: int = JACOBI_SWEEPS):
    """Eigenvalues (unordered) of a symmetric matrix by ``sweeps`` unrolled Jacobi sweeps (SX-safe).

    Each rotation zeroes a_pq with t = tan(phi) = 2 a_pq sgn(d) / (|d| + sqrt(d^2 + 4 a_pq^2)), d = a_qq - a_pp
    (the smaller root: |phi| <= pi/4), c = 1/sqrt(1 + t^2), s = t c, and updates only the two rows/columns
    p, q of the symmetric matrix (no trigonometric functions; a_pq = d = 0 gives t = 0). Pairs in the
    round-robin order of ``_round_robin``.
    """
    n = A.shape[0]
    a = [[A[i, j] for j in range(n)] for i in range(n)]
    pairs = _round_robin(n)
    for _ in range(sweeps):
        for p, q in pairs:
            apq, d = a[p][q], a[q][q] - a[p][p]
            den = ca.fmax(ca.fabs(d) + ca.sqrt(d * d + 4 * apq * apq), 1e-300)
            t = ca.copysign(2, d) * apq / den
            c = 1 / ca.sqrt(1 + t * t)
            s = t * c
            for r in range(n):
                if r in (p, q):
                    continue
                arp, arq = a[r][p], a[r][q]
                a[r][p] = a[p][r] = c * arp - s * arq
                a[r][q] = a[q][r] = s * arp + c * arq
            a[p][p], a[q][q] = a[p][p] - t * apq, a[q][q] + t * apq
            a[p][q] = a[q][p] = 0
    return [a[i][i] for i in range(n)]


def eig_extremes(lam):
    """(largest, smallest) of the eigenvalues ``lam`` (a list of scalars), by fmax/fmin in list order."""
    hi, lo = lam[0], lam[0]
    for x in lam[1:]:
        hi, lo = ca.fmax(hi, x), ca.fmin(lo, x)
    return hi, lo


def eig_ratio(lam):
    """Largest over smallest of the eigenvalues ``lam``: the 2-norm condition number of the symmetric positive
    definite matrix they belong to."""
    hi, lo = eig_extremes(lam)
    return hi / lo


def cond_spd(A, sweeps: int = JACOBI_SWEEPS):
    """2-norm condition number of a symmetric positive definite matrix (Jacobi eigenvalues)."""
    return eig_ratio(sym_eig_jacobi(A, sweeps))


def sym_eig_jacobi_trig(A, sweeps: int = JACOBI_SWEEPS):
    """The first version of ``sym_eig_jacobi`` (cyclic order, atan2/cos/sin per rotation, full row and column
    updates), kept for the expanded laws so that they stay the original ones."""
    n = A.shape[0]
    a = [[A[i, j] for j in range(n)] for i in range(n)]
    for _ in range(sweeps):
        for p in range(n - 1):
            for q in range(p + 1, n):
                # rotation in the (p, q) plane that zeroes a_pq; atan2 keeps a_pq = 0 NaN-free
                phi = 0.5 * ca.atan2(2 * a[p][q], a[q][q] - a[p][p])
                c, s = ca.cos(phi), ca.sin(phi)
                for k in range(n):               # columns: A <- A G
                    akp, akq = a[k][p], a[k][q]
                    a[k][p], a[k][q] = c * akp - s * akq, s * akp + c * akq
                for k in range(n):               # rows: A <- G^T A
                    apk, aqk = a[p][k], a[q][k]
                    a[p][k], a[q][k] = c * apk - s * aqk, s * apk + c * aqk
                a[p][q] = a[q][p] = 0            # exactly zero in exact arithmetic; drop the round-off
    return [a[i][i] for i in range(n)]


def cond_spd_trig(A, sweeps: int = JACOBI_SWEEPS):
    """2-norm condition number of a symmetric positive definite matrix (Jacobi eigenvalues)."""
    return eig_ratio(sym_eig_jacobi_trig(A, sweeps))


def far_from_singular(A, threshold):
    """1 when the LDL^T pivots of A - 2 threshold trace(A) I are all positive, else 0 (NaN: 0): a proof without
    eigenvalues that the symmetric positive semi-definite A has lambda_min > 2 threshold trace(A) >= 2 threshold
    lambda_max, so that ``damping_spd``'s ratio exceeds twice its threshold and its factor is exactly 0 (the factor
    2 is a margin far above the round-off of the Jacobi eigenvalues). About n^3/3 operations (72 for 6 x 6)
    instead of the sweeps' thousands: the laws compute their eigenvalues only when this is 0 (issue 21)."""
    n = A.shape[0]
    s = 2 * threshold * sum(A[i, i] for i in range(n))
    L, d, ok = {}, [], None
    for j in range(n):
        dj = A[j, j] - s - sum(L[j, k] * L[j, k] * d[k] for k in range(j))
        ok = dj > 0 if ok is None else ca.logic_and(ok, dj > 0)
        d.append(dj)
        for i in range(j + 1, n):
            L[i, j] = (A[i, j] - sum(L[i, k] * L[j, k] * d[k] for k in range(j))) / dj
    return ok


def damping_spd(A, threshold, lam_max, sweeps: int = JACOBI_SWEEPS):
    """(cond, factor, lambda^2) of the damped inverse of a symmetric positive semi-definite A (any size).

    s = lambda_min / lambda_max (``sweeps`` Jacobi sweeps, ``sym_eig_jacobi``); factor = 1 - (s / threshold)^2
    when s < threshold, else exactly 0; lambda^2 = lam_max * lambda_max * factor (relative to A's largest
    eigenvalue, so unit-free). cond = 1 / s, capped at COND_MAX."""
    hi, lo = eig_extremes(sym_eig_jacobi(A, sweeps))
    ratio = ca.fmax(lo, 0) / ca.fmax(hi, 1e-300)
    eps = threshold
    factor = ca.if_else(ratio < eps, 1 - (ratio / ca.fmax(eps, 1e-300)) ** 2, 0)
    cond = ca.if_else(ratio > 1 / COND_MAX, hi / ca.fmax(lo, 1e-300), COND_MAX)
    return cond, factor, lam_max * hi * factor


# --------------------------------------------------------------------------- 2x2 in closed form

def eig_spd2(A):
    """(largest, smallest) eigenvalue of a symmetric positive semi-definite 2x2 matrix, in closed form."""
    tr = A[0, 0] + A[1, 1]
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    disc = ca.sqrt(ca.fmax(tr ** 2 / 4 - det, 0))
    return tr / 2 + disc, tr / 2 - disc, det


def cond_spd2(A):
    """Condition number of a symmetric positive definite 2x2 matrix, in closed form (COND_MAX when singular)."""
    hi, lo, _ = eig_spd2(A)
    return ca.if_else(lo * COND_MAX > hi, hi / lo, COND_MAX)


def inv2(A):
    """A^-1 of a 2x2 matrix by its adjugate over the determinant (closed form, no pivoting)."""
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return ca.vertcat(ca.horzcat(A[1, 1], -A[0, 1]), ca.horzcat(-A[1, 0], A[0, 0])) / det


def damping_spd2(A, threshold, lam_max):
    """(lambda^2, factor) of the damped inverse of the SPD 2x2 ``A``: factor = 1 - (s / threshold)^2 for
    s = a_min / a_max < threshold (s from det / a_max^2, free of the cancellation in a_max - disc), else exactly
    0; lambda^2 = lam_max * a_max * factor (unit-free through the ratio)."""
    hi, _, det = eig_spd2(A)
    s = ca.fmax(det, 0) / hi ** 2
    active = ca.logic_and(threshold > 0, s < threshold)
    factor = ca.if_else(active, 1 - (s / threshold) ** 2, 0)
    return ca.if_else(active, lam_max * hi * factor, 0), factor


def damped_inv2(A, threshold, lam_max):
    """(A + lambda^2 I)^-1 and the damping factor; bit-identical to ``inv2(A)`` when the damping is off."""
    lam2, factor = damping_spd2(A, threshold, lam_max)
    return inv2(A + lam2 * ca.DM.eye(2)), factor
