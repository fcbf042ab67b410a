"""The plant's algebra on CasADi SX: 3-vectors, spatial (6-D) vectors and inertias, an LDL^T solve.

The helpers of the recursive dynamics (``recursive.py``), the contact plant (``table.py``) and the expanded RNS
model (``rns_spatial.py``), public here so that each module (and ``controller/``, which may import ``plant/``, not
the reverse) takes them from one place. Spatial vectors are ordered [linear; angular] (as in Pinocchio).

* 3-vectors and 3x3 matrices: ``cross3``, ``dot3``, ``skew``, ``sym3``, ``rot_sym``, ``skew_sym_pair``;
* spatial algebra on pairs (small SX objects, the recursions' representation): a link's placement in its parent
  is ``(E, r)`` (the child's axes in the parent's, the child's origin in the parent's frame), a motion (twist) a
  pair ``(v, w)``, a force (wrench) ``(f, n)``, a rigid-body inertia about a frame's origin ``(m, h, Ib)`` (mass,
  first moment m c, rotational inertia about the origin): ``motion_to_child`` ... ``body_inertia``;
* the same as 6x6 matrices (the expanded model): ``adjoint``, ``adjoint_inv``, ``spatial_inertia``,
  ``cross_force``;
* ``ldlt_solve``: an SPD solve without square roots (the forward dynamics from the CRBA).
"""
from __future__ import annotations

import casadi as ca


# ----------------------------------------------------------------------------- 3-vectors and 3x3 matrices
def cross3(a, b):
    """a x b of two 3-vectors (SX or lists), entry by entry."""
    return ca.vertcat(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def dot3(a, b):
    """a . b of two 3-vectors, entry by entry."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def sym3(m):
    """Symmetric 3x3 SX from the upper triangle of ``m`` (list of lists or SX)."""
    u = [[m[i, j] if isinstance(m, (ca.SX, ca.DM)) else m[i][j] for j in range(3)] for i in range(3)]
    return ca.vertcat(*[ca.horzcat(*[u[min(i, j)][max(i, j)] for j in range(3)]) for i in range(3)])


def rot_sym(E, A):
    """E A E^T for a symmetric A, only the upper triangle computed."""
    EA = E @ A
    return sym3([[sum(EA[i, k] * E[j, k] for k in range(3)) if j >= i else 0 for j in range(3)]
                 for i in range(3)])


def skew_sym_pair(a, b):
    """[a]x[b]x + [b]x[a]x (symmetric): = a b^T + b a^T - 2 (a.b) I."""
    d = dot3(a, b)
    return sym3([[a[i] * b[j] + b[i] * a[j] - (2 * d if i == j else 0) if j >= i else 0 for j in range(3)]
                 for i in range(3)])


def skew(v):
    """[v]x, the 3x3 cross-product matrix of v ([v]x u = v x u)."""
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))


# ----------------------------------------------------------------------------- spatial algebra (pairs)
def motion_to_child(E, r, V):
    """A twist in the parent's frame (at its origin) expressed in the child's (at the child's origin)."""
    v, w = V
    return E.T @ (v - cross3(r, w)), E.T @ w


def motion_to_parent(E, r, V):
    """Inverse of :func:`motion_to_child`: a twist in the child's frame in the parent's."""
    v, w = V
    Ew = E @ w
    return E @ v + cross3(r, Ew), Ew


def force_to_parent(E, r, F):
    """A wrench in the child's frame (moment about the child's origin) expressed in the parent's."""
    f, n = F
    Ef = E @ f
    return Ef, E @ n + cross3(r, Ef)


def force_to_child(E, r, F):
    """Inverse of :func:`force_to_parent`: a wrench in the parent's frame in the child's."""
    f, n = F
    return E.T @ f, E.T @ (n - cross3(r, f))


def motion_cross_motion(V, U):
    """V x U = [w x u + v x o; w x o] of two twists V = (v, w), U = (u, o)."""
    v, w = V
    u, o = U
    return cross3(w, u) + cross3(v, o), cross3(w, o)


def motion_cross_force(V, F):
    """V x* F = [w x f; v x f + w x n]."""
    v, w = V
    f, n = F
    return cross3(w, f), cross3(v, f) + cross3(w, n)


def inertia_times(I, V):
    """The momentum [m v - h x w; h x v + Ib w] of the inertia (m, h, Ib) moving with the twist V."""
    m, h, Ib = I
    v, w = V
    return m * v - cross3(h, w), cross3(h, v) + Ib @ w


def inertia_to_parent(E, r, I):
    """(m, h, Ib) about the child's origin in its axes -> about the parent's origin in the parent's axes."""
    m, h, Ib = I
    hr = E @ h
    Ib_p = rot_sym(E, Ib) - skew_sym_pair(hr, r) - m * skew_sym_pair(r, r) / 2
    return m, hr + m * r, Ib_p


def inertia_to_child(E, r, I):
    """Inverse of :func:`inertia_to_parent`."""
    m, h, Ib = I
    Ib_o = Ib + skew_sym_pair(h, r) - m * skew_sym_pair(r, r) / 2
    return m, E.T @ (h - m * r), rot_sym(E.T, Ib_o)


def inertia_add(A, B):
    """The sum of two inertias (m, h, Ib) about the same frame."""
    return A[0] + B[0], A[1] + B[1], A[2] + B[2]


def add(a, b):
    """The sum of two spatial vectors given as pairs (motions or forces)."""
    return a[0] + b[0], a[1] + b[1]


def sub(a, b):
    """The difference of two spatial vectors given as pairs."""
    return a[0] - b[0], a[1] - b[1]


def scale(a, s):
    """A spatial vector (a pair) times the scalar s."""
    return a[0] * s, a[1] * s


def dot6(a, b):
    """The scalar product of two pairs: a motion and a force give the power."""
    return dot3(a[0], b[0]) + dot3(a[1], b[1])


def vec6(a):
    """A pair as one 6-vector [first; second]."""
    return ca.vertcat(a[0], a[1])


def split6(x):
    """A 6-vector as a pair (x[0:3], x[3:6])."""
    return x[0:3], x[3:6]


def body_inertia(m, c, I_c):
    """(m, h, Ib) about the body origin from the mass, CoM and the inertia about the CoM."""
    h = m * c
    return m, h, sym3(I_c) - skew_sym_pair(h, c) / 2


# ----------------------------------------------------------------------------- spatial algebra (6x6 matrices)
def adjoint(R, p):
    """Ad of the pose (R, p): maps a twist [v; w] in the child frame to the parent frame."""
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(R, skew(p) @ R), ca.horzcat(Z, R))


def adjoint_inv(R, p):
    """Ad of the inverse pose: maps a twist [v; w] in the parent frame to the child frame."""
    Z = ca.SX.zeros(3, 3)
    return ca.vertcat(ca.horzcat(R.T, -R.T @ skew(p)), ca.horzcat(Z, R.T))


def spatial_inertia(m, c, I_c):
    """6x6 spatial inertia about the body origin, in the body frame, [linear; angular] ordering."""
    C = skew(c)
    return ca.vertcat(ca.horzcat(m * ca.SX.eye(3), -m * C), ca.horzcat(m * C, I_c - m * (C @ C)))


def cross_force(V, F):
    """V x* F for a twist V = [v; w] and a wrench F = [f; n]: [w x f; v x f + w x n]."""
    v, w, f, n = V[0:3], V[3:6], F[0:3], F[3:6]
    return ca.vertcat(ca.cross(w, f), ca.cross(v, f) + ca.cross(w, n))


# ----------------------------------------------------------------------------- solves
def ldlt_solve(A, b):
    """x = A^-1 b for a symmetric positive definite A (unrolled LDL^T, no square roots)."""
    n = A.shape[0]
    a = [[A[i, j] for j in range(n)] for i in range(n)]
    L = [[0] * n for _ in range(n)]
    D = [0] * n
    for j in range(n):
        Ld = [L[j][k] * D[k] for k in range(j)]
        D[j] = a[j][j] - sum(Ld[k] * L[j][k] for k in range(j))
        inv = 1 / D[j]
        for i in range(j + 1, n):
            L[i][j] = (a[i][j] - sum(L[i][k] * Ld[k] for k in range(j))) * inv
    y = [0] * n
    for i in range(n):
        y[i] = b[i] - sum(L[i][k] * y[k] for k in range(i))
    x = [0] * n
    for i in reversed(range(n)):
        x[i] = y[i] / D[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))
    return ca.vertcat(*x)
