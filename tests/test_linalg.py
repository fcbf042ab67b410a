"""The laws' linear algebra (controller/linalg.py) and the plant's algebra (plant/algebra.py) against numpy.

Every public helper is built on SX symbols, turned into a casadi Function (as the laws use them) and evaluated on
random matrices: the solves by their residual, the factorisations by their reconstruction (and their shape:
triangular, orthonormal), the damped inverses and the damping rules by their formulas, the eigenvalues and
condition numbers against numpy's, the spatial algebra against the 6x6 matrices of its definitions. A sign, a
transpose or a factor of 2 in any of them fails a check by orders of magnitude more than the tolerances."""
import casadi as ca
import numpy as np
import pytest

from rnsfmu.controller import linalg as la
from rnsfmu.plant import algebra as al

RNG_SEED = 20261222
TOL = 1e-11


def num(fn, *args):
    """``fn`` built on SX symbols shaped like the numpy ``args`` (scalars, vectors, matrices), evaluated on them as a
    casadi Function: a numpy array, or a tuple of them when ``fn`` returns a tuple."""
    syms = [ca.SX.sym(f"a{i}", *np.shape(a)) for i, a in enumerate(args)]
    out = fn(*syms)
    outs = list(out) if isinstance(out, tuple) else [out]
    f = ca.Function("f", syms, [ca.SX(o) for o in outs])
    res = f.call([ca.DM(np.asarray(a, dtype=float)) for a in args])
    res = [np.array(r) for r in res]
    res = [float(r.item()) if r.size == 1 else r.ravel() if r.shape[1] == 1 else r for r in res]
    return tuple(res) if isinstance(out, tuple) else res[0]


def rel(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(np.max(np.abs(b)), 1e-300)


@pytest.fixture
def rng():
    return np.random.default_rng(RNG_SEED)


def spd(rng, n, cond=50.0):
    """A random symmetric positive definite n x n matrix with condition number ``cond``."""
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return Q @ np.diag(np.geomspace(1.0, cond, n)) @ Q.T * rng.uniform(0.5, 5.0)


def lower(rng, n):
    return np.tril(rng.normal(size=(n, n))) + np.diag(rng.uniform(1.0, 2.0, n) * rng.choice([-1, 1], n))


# ------------------------------------------------------------------ solves: the residual

@pytest.mark.parametrize("n", [2, 3, 6, 7])
def test_spd_solves_have_a_small_residual(rng, n):
    for _ in range(3):
        A, B = spd(rng, n), rng.normal(size=(n, 3))
        for solve in (la.chol_solve, la.chol_solve_fast, la.qr_solve):
            X = num(solve, A, B)
            assert rel(A @ X, B) < TOL, solve.__name__
            assert rel(X, np.linalg.solve(A, B)) < 1e3 * TOL, solve.__name__


@pytest.mark.parametrize("n", [3, 6])
def test_general_square_solves(rng, n):
    """qr_solve and qr_solve_vec need no symmetry; a random (non-symmetric) A."""
    for _ in range(3):
        A, b = rng.normal(size=(n, n)) + n * np.eye(n), rng.normal(size=n)
        assert rel(A @ num(la.qr_solve_vec, A, b), b) < TOL
        B = rng.normal(size=(n, 2))
        assert rel(A @ num(la.qr_solve, A, B), B) < TOL


def test_triangular_solves(rng):
    L, B = lower(rng, 6), rng.normal(size=(6, 4))
    assert rel(L @ num(la.tri_solve, L, B), B) < TOL
    assert rel(L.T @ num(lambda L_, B_: la.tri_solve(L_, B_, transpose=True), L, B), B) < TOL
    R = L.T                                             # upper triangular
    assert rel(R @ num(la.back_substitute, R, B), B) < TOL
    assert rel(R.T @ num(lambda R_, B_: la.back_substitute(R_, B_, transpose=True), R, B), B) < TOL


# ------------------------------------------------------------------ factorisations: the reconstruction

@pytest.mark.parametrize("n", [2, 6, 7])
def test_cholesky_reconstructs(rng, n):
    A = spd(rng, n)
    L = num(la.cholesky, A)
    assert np.all(np.triu(L, 1) == 0) and np.all(np.diag(L) > 0)
    assert rel(L @ L.T, A) < TOL
    assert rel(L, np.linalg.cholesky(A)) < TOL


@pytest.mark.parametrize("shape", [(6, 6), (7, 6), (7, 3), (3, 2)])
def test_householder_qr_reconstructs(rng, shape):
    A = rng.normal(size=shape)
    Q, R = num(la.householder_qr, A)
    m, n = shape
    assert Q.shape == (m, n) and R.shape == (n, n)
    assert np.all(np.tril(R, -1) == 0)
    assert rel(Q.T @ Q, np.eye(n)) < TOL
    assert rel(Q @ R, A) < TOL


def test_pinv_wide(rng):
    A = rng.normal(size=(6, 7))                         # wide, full row rank (M_Al of the Panda)
    P, Q = num(la.pinv_wide, A)
    assert rel(P, np.linalg.pinv(A)) < 1e3 * TOL
    assert rel(A @ P, np.eye(6)) < TOL
    assert rel(Q @ Q.T, P @ A) < TOL                     # I - A^+ A = I - Q Q^T


# ------------------------------------------------------------------ products and damped inverses: the formulas

def test_gram_trace_blkdiag(rng):
    Y = rng.normal(size=(7, 6))
    G = num(la.gram, Y)
    assert rel(G, Y.T @ Y) < TOL and np.array_equal(G, G.T)
    A = rng.normal(size=(5, 5))
    assert num(la.trace_scale, A) == pytest.approx(np.trace(A) / 5, rel=1e-14)
    R = rng.normal(size=(3, 3))
    assert np.array_equal(num(la.blkdiag2, R), np.block([[R, np.zeros((3, 3))], [np.zeros((3, 3)), R]]))


@pytest.mark.parametrize("lam2", [1e-3, 0.5])
def test_damped_right_inverse_formula(rng, lam2):
    A, B = rng.normal(size=(6, 7)), rng.normal(size=(6, 2))
    X = num(lambda A_, B_: la.damped_right_inverse(A_, B_, lam2), A, B)
    assert rel(X, A.T @ np.linalg.solve(A @ A.T + lam2 * np.eye(6), B)) < TOL
    assert rel(X, np.linalg.pinv(A) @ B) > 1e-4        # the damping acts (not the plain pseudoinverse)


# ------------------------------------------------------------------ eigenvalues, conditions, the damping rules

@pytest.mark.parametrize("n", [3, 6, 7])
def test_jacobi_eigenvalues_and_conditions(rng, n):
    for _ in range(3):
        A = spd(rng, n, cond=rng.uniform(2, 1e3))
        ref = np.linalg.eigvalsh(A)
        assert rel(np.sort(num(lambda A_: ca.vertcat(*la.sym_eig_jacobi(A_)), A)), ref) < TOL
        assert rel(np.sort(num(lambda A_: ca.vertcat(*la.sym_eig_jacobi_trig(A_)), A)), ref) < TOL
        assert num(la.cond_spd, A) == pytest.approx(np.linalg.cond(A), rel=1e-9)
        assert num(la.cond_spd_trig, A) == pytest.approx(np.linalg.cond(A), rel=1e-9)


def test_damping_spd_rule(rng):
    """factor = 1 - (s / threshold)^2 below the threshold (s = lambda_min / lambda_max), exactly 0 above;
    lambda^2 = lam_max lambda_max factor; cond = 1 / s."""
    lam_max = 1e-3
    for cond in (1e2, 1e5, 1e7):
        A = spd(rng, 6, cond=cond)
        ev = np.linalg.eigvalsh(A)
        s = ev[0] / ev[-1]
        for threshold in (1e-3, 1e-6):
            c, factor, lam2 = num(lambda A_: la.damping_spd(A_, threshold, lam_max), A)
            assert float(c) == pytest.approx(1 / s, rel=1e-8)
            if s < threshold:
                assert float(factor) == pytest.approx(1 - (s / threshold) ** 2, rel=1e-8)
                assert float(lam2) == pytest.approx(lam_max * ev[-1] * (1 - (s / threshold) ** 2), rel=1e-8)
            else:
                assert float(factor) == 0.0 and float(lam2) == 0.0


def test_far_from_singular_is_a_proof_that_the_damping_factor_is_zero(rng):
    """far_from_singular(A, threshold) = 1 only where damping_spd's factor is 0, and it is 1 where the eigenvalue
    ratio s exceeds twice the threshold by a margin (the trace bound: lambda_min > 2 threshold trace(A)); a
    singular A, a NaN and threshold 1 (damped everywhere) give 0."""
    A_, t_ = ca.SX.sym("A", 6, 6), ca.SX.sym("t")
    far_f = ca.Function("far", [A_, t_], [la.far_from_singular(A_, t_)])
    factor_f = ca.Function("factor", [A_, t_], [la.damping_spd(A_, t_, 1e-3, 5)[1]])
    seen = {0: 0, 1: 0}
    for cond in (3.0, 1e2, 1e3, 1e4, 1e6, 1e9):
        for _ in range(20):
            A = spd(rng, 6, cond=cond)
            ev = np.linalg.eigvalsh(A)
            s, tr = ev[0] / ev[-1], np.trace(A)
            for threshold in (1e-7, 1e-4, 1e-3, 1e-2, 1.0):
                far, factor = float(far_f(A, threshold)), float(factor_f(A, threshold))
                seen[int(far)] += 1
                if far:
                    assert factor == 0.0 and s > 2 * threshold
                if ev[0] > 2.01 * threshold * tr:
                    assert far == 1.0, (cond, threshold)
    assert seen[0] > 50 and seen[1] > 50                    # both answers occur
    singular = spd(rng, 6)
    singular[:, 0] = singular[0, :] = 0.0
    assert float(far_f(singular, 1e-7)) == 0.0 and float(far_f(np.full((6, 6), np.nan), 1e-7)) == 0.0
    assert float(far_f(spd(rng, 6), 0.0)) == 1.0


def test_2x2_closed_forms(rng):
    for _ in range(5):
        A = spd(rng, 2, cond=rng.uniform(1.5, 1e4))
        hi, lo, det = num(la.eig_spd2, A)
        assert [float(lo), float(hi)] == pytest.approx(np.linalg.eigvalsh(A).tolist(), rel=1e-9)
        assert float(det) == pytest.approx(np.linalg.det(A), rel=1e-12)
        assert float(num(la.cond_spd2, A)) == pytest.approx(np.linalg.cond(A), rel=1e-8)
        G = rng.normal(size=(2, 2))                     # inv2 needs no symmetry
        assert rel(num(la.inv2, G), np.linalg.inv(G)) < TOL
    assert float(num(la.cond_spd2, np.diag([2.0, 0.0]))) == la.COND_MAX


def test_2x2_damping_rule_and_damped_inverse(rng):
    lam_max = 1e-3
    for cond, threshold in ((10.0, 1e-3), (1e5, 1e-3), (1e5, 0.0)):
        A = spd(rng, 2, cond=cond)
        ev = np.linalg.eigvalsh(A)
        s = ev[0] / ev[1]
        lam2, factor = num(lambda A_: la.damping_spd2(A_, threshold, lam_max), A)
        Ainv, factor2 = num(lambda A_: la.damped_inv2(A_, threshold, lam_max), A)
        assert float(factor2) == float(factor)
        if threshold > 0 and s < threshold:
            f = 1 - (s / threshold) ** 2
            assert float(factor) == pytest.approx(f, rel=1e-6)
            assert float(lam2) == pytest.approx(lam_max * ev[1] * f, rel=1e-6)
            assert rel(Ainv, np.linalg.inv(A + float(lam2) * np.eye(2))) < 1e-9
            assert rel(Ainv, np.linalg.inv(A)) > 1e-3    # damped: not A^-1
        else:                                           # off: exactly the undamped inverse, bit for bit
            assert float(factor) == 0.0 and float(lam2) == 0.0
            assert np.array_equal(Ainv, num(la.inv2, A))


# ------------------------------------------------------------------ plant/algebra.py: 3-vectors and spatial algebra

def sk(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def test_three_vectors(rng):
    a, b = rng.normal(size=3), rng.normal(size=3)
    assert rel(num(al.cross3, a, b), np.cross(a, b)) < TOL
    assert float(num(al.dot3, a, b)) == pytest.approx(a @ b, rel=1e-14)
    assert np.array_equal(num(al.skew, a), sk(a))
    M = rng.normal(size=(3, 3))
    S = num(al.sym3, M)
    assert np.array_equal(S, np.triu(M) + np.triu(M, 1).T)
    E, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    A = M + M.T
    assert rel(num(al.rot_sym, E, A), E @ A @ E.T) < TOL
    assert rel(num(al.skew_sym_pair, a, b), sk(a) @ sk(b) + sk(b) @ sk(a)) < TOL


def X_child(E, r):
    """The 6x6 motion transform parent -> child of the placement (E, r) (Featherstone, [linear; angular])."""
    return np.block([[E.T, -E.T @ sk(r)], [np.zeros((3, 3)), E.T]])


def test_spatial_algebra_against_matrices(rng):
    E, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    r, V, F = rng.normal(size=3), rng.normal(size=6), rng.normal(size=6)
    X = X_child(E, r)
    pair = lambda f: (lambda E_, r_, x_: al.vec6(f(E_, r_, al.split6(x_))))   # noqa: E731
    assert rel(num(pair(al.motion_to_child), E, r, V), X @ V) < TOL
    assert rel(num(pair(al.motion_to_parent), E, r, V), np.linalg.solve(X, V)) < TOL
    assert rel(num(pair(al.force_to_parent), E, r, F), X.T @ F) < TOL
    assert rel(num(pair(al.force_to_child), E, r, F), np.linalg.solve(X.T, F)) < TOL
    assert rel(num(lambda R_, p_: al.adjoint_inv(R_, p_), E, r), X) < TOL
    assert rel(num(al.adjoint, E, r) @ X, np.eye(6)) < TOL
    U = rng.normal(size=6)
    crm = np.block([[sk(V[3:]), sk(V[:3])], [np.zeros((3, 3)), sk(V[3:])]])      # V x
    assert rel(num(lambda a, b: al.vec6(al.motion_cross_motion(al.split6(a), al.split6(b))), V, U), crm @ U) < TOL
    assert rel(num(lambda a, b: al.vec6(al.motion_cross_force(al.split6(a), al.split6(b))), V, F), -crm.T @ F) < TOL
    assert rel(num(al.cross_force, V, F), -crm.T @ F) < TOL
    assert float(num(lambda a, b: al.dot6(al.split6(a), al.split6(b)), V, F)) == pytest.approx(V @ F, rel=1e-13)
    assert rel(num(lambda a, b: al.vec6(al.add(al.split6(a), al.split6(b))), V, U), V + U) < TOL
    assert rel(num(lambda a, b: al.vec6(al.sub(al.split6(a), al.split6(b))), V, U), V - U) < TOL
    assert rel(num(lambda a: al.vec6(al.scale(al.split6(a), 2.5)), V), 2.5 * V) < TOL


def test_inertias_against_matrices(rng):
    m, c = rng.uniform(0.5, 3.0), rng.normal(size=3)
    Ic = spd(rng, 3, cond=5.0)
    I6 = num(lambda m_, c_, I_: al.spatial_inertia(m_, c_, I_), m, c, Ic)
    ref = np.block([[m * np.eye(3), -m * sk(c)], [m * sk(c), Ic - m * sk(c) @ sk(c)]])
    assert rel(I6, ref) < TOL

    def as6(I):
        mm, h, Ib = I
        return ca.vertcat(ca.horzcat(mm * ca.SX.eye(3), -ca.skew(h)), ca.horzcat(ca.skew(h), Ib))
    body = lambda m_, c_, I_: as6(al.body_inertia(m_, c_, I_))     # noqa: E731
    assert rel(num(body, m, c, Ic), ref) < TOL
    V = rng.normal(size=6)
    assert rel(num(lambda m_, c_, I_, v: al.vec6(al.inertia_times(al.body_inertia(m_, c_, I_), al.split6(v))),
                   m, c, Ic, V), ref @ V) < TOL
    E, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    r = rng.normal(size=3)
    X = X_child(E, r)
    up = lambda m_, c_, I_, E_, r_: as6(al.inertia_to_parent(E_, r_, al.body_inertia(m_, c_, I_)))    # noqa: E731
    assert rel(num(up, m, c, Ic, E, r), X.T @ ref @ X) < TOL
    down = lambda m_, c_, I_, E_, r_: as6(al.inertia_to_child(E_, r_, al.inertia_to_parent(      # noqa: E731
        E_, r_, al.body_inertia(m_, c_, I_))))
    assert rel(num(down, m, c, Ic, E, r), ref) < TOL
    two = lambda m_, c_, I_: as6(al.inertia_add(al.body_inertia(m_, c_, I_), al.body_inertia(m_, c_, I_)))  # noqa: E731
    assert rel(num(two, m, c, Ic), 2 * ref) < TOL


def test_ldlt_solve_residual(rng):
    for n in (3, 7):
        A, b = spd(rng, n, cond=1e3), rng.normal(size=n)
        assert rel(A @ num(al.ldlt_solve, A, b), b) < TOL
