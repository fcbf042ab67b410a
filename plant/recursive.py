"""Recursive (Featherstone / Pinocchio-style) dynamics of a serial arm as compact CasADi SX graphs.

The same model, parameters (the flat vector ``p`` of :class:`~rnsfmu.plant.parameters.ParameterLayout`)
and conventions as :class:`~rnsfmu.plant.dynamics.ArmModel` (world frame, spatial vectors [linear;
angular], ``w_ee`` the wrench on the EE point in world axes), but built link by link in the links' own
frames with 6-D spatial algebra instead of expanded world-frame matrices: RNEA, CRBA, ABA, the EE
Jacobian and bias acceleration, and the (6 + n) terms of the EE-rooted RNS model
(:class:`~rnsfmu.plant.rns_spatial.SpatialRNSModel`) assembled from the fixed-base recursions. The
generated C is a few times smaller (``Function.n_instructions()``) and faster.

Representation (all small SX objects; constant zeros/ones of the structure simplify away):
* a link's placement in its parent: ``(E, r)``: the child's axes in the parent's (3x3), the child's
  origin in the parent's frame (3); a motion (twist) is a pair ``(v, w)``, a force (wrench) ``(f, n)``;
* a rigid-body inertia about a frame's origin: ``(m, h, Ib)``: mass, first moment m c, rotational
  inertia about the origin (3x3, symmetric).
The algebra of these pairs (and of 3-vectors) is :mod:`rnsfmu.plant.algebra`'s.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .algebra import (add, body_inertia, cross3, dot3, dot6, force_to_child, force_to_parent, inertia_add,
                      inertia_times, inertia_to_child, inertia_to_parent, ldlt_solve, motion_cross_force,
                      motion_cross_motion, motion_to_child, rot_sym, scale, split6, sub, sym3, vec6)
from .description import ArmDescription
from .parameters import ParameterLayout


def _snap(a, tol=1e-14):
    """Constant structure matrices with round-off zeros (6e-17 from URDF rpy) made exactly 0 / +-1."""
    a = np.array(a, dtype=float)
    a[np.abs(a) < tol] = 0.0
    a[np.abs(np.abs(a) - 1.0) < tol] = np.sign(a[np.abs(np.abs(a) - 1.0) < tol])
    return a


def axis_rotation(axis, angle):
    """Rotation by ``angle`` about the constant unit ``axis``; exact cos/sin entries for coordinate axes."""
    c, s = ca.cos(angle), ca.sin(angle)
    ax = np.asarray(axis, float)
    i = int(np.argmax(np.abs(ax)))
    if abs(abs(ax[i]) - 1.0) < 1e-14:
        s = s * float(np.sign(ax[i]))
        j, k = (i + 1) % 3, (i + 2) % 3
        R = [[0] * 3 for _ in range(3)]
        R[i][i] = 1
        R[j][j], R[k][k], R[j][k], R[k][j] = c, c, -s, s
        return ca.vertcat(*[ca.horzcat(*row) for row in R])
    K = ca.DM(np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]]))
    return ca.DM.eye(3) + s * K + (1 - c) * (K @ K)


@dataclass
class Pose:
    """Local placements and world poses of every link at one configuration."""

    E: list      # E[k]: link k's axes in its parent's frame
    r: list      # r[k]: link k's origin in its parent's frame
    R: list      # world orientation of link k
    o: list      # world position of link k's origin (= joint k's origin)
    z: list      # world joint axes
    R_ee: ca.SX
    p_ee: ca.SX


class RecursiveArm:
    """Recursive dynamics of an arm description, in the flat parameter vector ``p`` of ``ArmModel``."""

    def __init__(self, desc: ArmDescription):
        self.desc = desc
        self.n = desc.n
        self.layout = ParameterLayout(desc)
        self.np = len(self.layout)
        self.axes = [_snap(j.axis) for j in desc.joints]
        self.origin_rot = [_snap(j.origin_rot) for j in desc.joints]
        self.ee_rot = _snap(desc.ee_rot)

    # ------------------------------------------------------------------ parameters, kinematics
    def unpack(self, p):
        par = self.layout.unpack(p)
        par["I"] = [body_inertia(par["mass"][k], par["com"][k], par["inertia"][k]) for k in range(self.n)]
        par["I_base"] = body_inertia(par["base_mass"], par["base_com"], par["base_inertia"])
        return par

    def pose(self, q, par) -> Pose:
        E, r, R, o, z = [], [], [], [], []
        R_prev, o_prev = None, None
        for k in range(self.n):
            Ek = ca.DM(self.origin_rot[k]) @ axis_rotation(self.axes[k], q[k])
            rk = par["origin"][k]
            if R_prev is None:
                Rk, ok = Ek, rk
            else:
                Rk, ok = R_prev @ Ek, o_prev + R_prev @ rk
            E.append(Ek), r.append(rk), R.append(Rk), o.append(ok), z.append(Rk @ ca.DM(self.axes[k]))
            R_prev, o_prev = Rk, ok
        return Pose(E, r, R, o, z, R_prev @ ca.DM(self.ee_rot), o_prev + R_prev @ par["ee"])

    def _S(self, k):
        return ca.DM.zeros(3), ca.DM(self.axes[k])

    def _ext_local(self, pose, par, wrench_ee):
        """The EE wrench (world axes, at the EE point) in link n's frame, moment about its origin."""
        Rn = pose.R[-1]
        f = Rn.T @ wrench_ee[0:3]
        return f, Rn.T @ wrench_ee[3:6] + cross3(par["ee"], f)

    # ------------------------------------------------------------------ recursions
    def velocities(self, q, qd, pose):
        """Body twists v_k (link frames) and the velocity-product accelerations c_k = v_k x S_k qd_k."""
        V, C = [], []
        prev = None
        for k in range(self.n):
            Sk = scale(self._S(k), qd[k])
            if prev is None:
                vk, ck = Sk, (ca.DM.zeros(3), ca.DM.zeros(3))
            else:
                vk = add(motion_to_child(pose.E[k], pose.r[k], prev), Sk)
                ck = motion_cross_motion(vk, Sk)
            V.append(vk), C.append(ck)
            prev = vk
        return V, C

    def rnea_pass(self, q, qd, qdd, par, pose=None, wrench_ee=None, gravity=True):
        """RNEA: (tau (n), base wrench (6; on link 1 by the base, world axes, moment about the origin),
        link twists, link accelerations (without the gravity offset when ``gravity`` is False))."""
        pose = pose or self.pose(q, par)
        n = self.n
        V, _ = self.velocities(q, qd, pose)
        a_prev = (-par["gravity"], ca.DM.zeros(3)) if gravity else (ca.DM.zeros(3), ca.DM.zeros(3))
        A, F = [], []
        for k in range(n):
            vk = V[k]
            Sk = self._S(k)
            ak = motion_to_child(pose.E[k], pose.r[k], a_prev)
            if qdd is not None:
                ak = add(ak, scale(Sk, qdd[k]))
            if k > 0:
                ak = add(ak, motion_cross_motion(vk, scale(Sk, qd[k])))
            I = par["I"][k]
            fk = add(inertia_times(I, ak), motion_cross_force(vk, inertia_times(I, vk)))
            A.append(ak), F.append(fk)
            a_prev = ak
        if wrench_ee is not None:
            F[-1] = sub(F[-1], self._ext_local(pose, par, wrench_ee))
        tau = [None] * n
        for k in reversed(range(n)):
            tau[k] = dot6(self._S(k), F[k])
            fp = force_to_parent(pose.E[k], pose.r[k], F[k])
            if k > 0:
                F[k - 1] = add(F[k - 1], fp)
            else:
                base = fp
        return ca.vertcat(*tau), vec6(base), V, A

    def crba(self, q, par, pose=None):
        """(M, columns F_j = Ic_j S_j expressed in the base frame (6 x n), composite inertia of all links
        about the base origin in base axes as (m, h, Ib))."""
        pose = pose or self.pose(q, par)
        n = self.n
        Ic = list(par["I"])
        M = [[0] * n for _ in range(n)]
        Fb = [None] * n
        for k in reversed(range(n)):
            F = inertia_times(Ic[k], self._S(k))
            M[k][k] = dot6(self._S(k), F)
            for j in reversed(range(k)):
                F = force_to_parent(pose.E[j + 1], pose.r[j + 1], F)
                M[j][k] = M[k][j] = dot6(self._S(j), F)
            Fb[k] = vec6(force_to_parent(pose.E[0], pose.r[0], F))
            parent = inertia_to_parent(pose.E[k], pose.r[k], Ic[k])
            if k > 0:
                Ic[k - 1] = inertia_add(Ic[k - 1], parent)
            else:
                Ic_base = parent
        Mm = ca.vertcat(*[ca.horzcat(*row) for row in M])
        return Mm, ca.horzcat(*Fb), Ic_base

    def aba(self, q, qd, tau, par, pose=None, wrench_ee=None):
        """Articulated-body algorithm: qdd of M qdd + c + g = tau + J6^T w_ee."""
        pose = pose or self.pose(q, par)
        n = self.n
        V, C = self.velocities(q, qd, pose)
        IA, pA = [], []
        for k in range(n):
            m, h, Ib = par["I"][k]
            H = ca.SX(ca.skew(h)) if isinstance(h, ca.SX) else ca.skew(h)
            IA.append([[m * ca.SX.eye(3), -H], [H, Ib]])        # [[A, B], [B^T, Cm]]
            pA.append(motion_cross_force(V[k], inertia_times(par["I"][k], V[k])))
        if wrench_ee is not None:
            pA[-1] = sub(pA[-1], self._ext_local(pose, par, wrench_ee))
        U, D, u = [None] * n, [None] * n, [None] * n
        for k in reversed(range(n)):
            a = ca.DM(self.axes[k])
            (A_, B_), (_, C_) = IA[k]
            Uk = (B_ @ a, C_ @ a)                               # IA S, S = [0; a]
            Dk = dot3(a, Uk[1])
            uk = tau[k] - dot3(a, pA[k][1])
            U[k], D[k], u[k] = Uk, Dk, uk
            if k == 0:
                break
            Dinv = 1 / Dk
            D[k] = Dinv
            # Ia = IA - U U^T / D, pa = pA + Ia c + U u / D
            U0, U1 = Uk[0] * Dinv, Uk[1] * Dinv
            Aa = A_ - sym3([[Uk[0][i] * U0[j] for j in range(3)] for i in range(3)])
            Ba = B_ - ca.horzcat(*[Uk[0] * U1[j] for j in range(3)])
            Ca = C_ - sym3([[Uk[1][i] * U1[j] for j in range(3)] for i in range(3)])
            c0, c1 = C[k]
            pa = (pA[k][0] + Aa @ c0 + Ba @ c1 + U0 * uk, pA[k][1] + Ba.T @ c0 + Ca @ c1 + U1 * uk)
            # to the parent: rotate the blocks, then shift (X^T Ia X with X = [[I, -P], [0, I]], P = [r]x)
            E, r = pose.E[k], pose.r[k]
            Ar, Br, Cr = rot_sym(E, Aa), E @ Ba @ E.T, rot_sym(E, Ca)
            P = ca.skew(r)
            AP = Ar @ P
            Bp = Br - AP
            PB = P @ Br
            PAP = P @ AP
            Cp = Cr - sym3([[PAP[i, j] - PB[i, j] - PB[j, i] if j >= i else 0 for j in range(3)]
                             for i in range(3)])
            (A0, B0), (_, C0) = IA[k - 1]
            IA[k - 1] = [[A0 + Ar, B0 + Bp], [None, C0 + Cp]]
            pA[k - 1] = add(pA[k - 1], force_to_parent(E, r, pa))
        qdd = [None] * n
        a_prev = (-par["gravity"], ca.DM.zeros(3))
        for k in range(n):
            ak = add(motion_to_child(pose.E[k], pose.r[k], a_prev), C[k])
            qdd[k] = (u[k] - dot6(U[k], ak)) * (D[k] if k > 0 else 1 / D[k])     # D[k]: 1/D_k for k > 0
            ak = add(ak, scale(self._S(k), qdd[k]))
            a_prev = ak
        return ca.vertcat(*qdd)

    # ------------------------------------------------------------------ EE quantities
    def jacobian(self, pose):
        """J6 (6 x n): the EE twist [v_EE; omega] in world axes at the EE point."""
        return ca.horzcat(*[ca.vertcat(cross3(pose.z[j], pose.p_ee - pose.o[j]), pose.z[j]) for j in range(self.n)])

    def ee_bias(self, pose, par, V, A):
        """From link n's twist and (gravity-free, qdd = 0) acceleration: (J6dot qd in the world (classical
        acceleration of the EE point; angular acceleration), the LOCAL spatial acceleration of the EE frame
        (= dJ_A/dt theta_dot of the RNS model), the EE body twist in the EE frame)."""
        e, Rn, Ree = par["ee"], pose.R[-1], ca.DM(self.ee_rot)
        (v, w), (al, alpha) = V[-1], A[-1]
        a_cl = al + cross3(w, v) + cross3(alpha, e) + cross3(w, cross3(w, e))
        world = ca.vertcat(Rn @ a_cl, Rn @ alpha)
        local = ca.vertcat(Ree.T @ (al + cross3(alpha, e)), Ree.T @ alpha)
        twist = ca.vertcat(Ree.T @ (v + cross3(w, e)), Ree.T @ w)
        return world, local, twist

    # ------------------------------------------------------------------ ArmModel-compatible API
    def mass_matrix(self, q, p):
        par = self.unpack(p)
        return self.crba(q, par)[0]

    def rnea(self, q, qd, qdd, p, wrench_ee=None, gravity=True):
        par = self.unpack(p)
        tau, base, _, _ = self.rnea_pass(q, qd, qdd, par, wrench_ee=wrench_ee, gravity=gravity)
        return tau, base

    def coriolis(self, q, qd, p):
        return self.rnea(q, qd, None, p, gravity=False)[0]

    def gravity_vector(self, q, p):
        return self.rnea(q, 0 * q, None, p)[0]

    def jdot_qd(self, q, qd, p):
        par = self.unpack(p)
        pose = self.pose(q, par)
        _, _, V, A = self.rnea_pass(q, qd, None, par, pose, gravity=False)
        return self.ee_bias(pose, par, V, A)[0]

    def forward_dynamics(self, q, qd, tau, p, wrench_ee=None, method="aba"):
        """qdd by the ABA (``method="aba"``) or by CRBA + RNEA + LDL^T (``"crba"``)."""
        par = self.unpack(p)
        pose = self.pose(q, par)
        if method == "aba":
            return self.aba(q, qd, tau, par, pose, wrench_ee)
        b, _, _, _ = self.rnea_pass(q, qd, None, par, pose, wrench_ee=wrench_ee)
        return ldlt_solve(self.crba(q, par, pose)[0], tau - b)

    def kinetic_energy(self, q, qd, p):
        par = self.unpack(p)
        V, _ = self.velocities(q, qd, self.pose(q, par))
        return sum(0.5 * dot6(V[k], inertia_times(par["I"][k], V[k])) for k in range(self.n))

    def potential_energy(self, q, p):
        par = self.unpack(p)
        pose = self.pose(q, par)
        return -sum(par["mass"][k] * dot3(par["gravity"], pose.o[k] + pose.R[k] @ par["com"][k])
                    for k in range(self.n))

    def symbols(self):
        n = self.n
        return (ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("qdd", n), ca.SX.sym("tau", n),
                ca.SX.sym("w_ee", 6), ca.SX.sym("p", self.np))

    def functions(self, cse=True) -> dict[str, ca.Function]:
        """The Functions of ``ArmModel.functions()`` (same names, inputs and outputs), recursive."""
        q, qd, qdd, tau, w_ee, p = self.symbols()
        par = self.unpack(p)
        pose = self.pose(q, par)
        opts = {"cse": cse}
        tau_id, base, _, _ = self.rnea_pass(q, qd, qdd, par, pose, wrench_ee=w_ee)
        return {
            "M": ca.Function("M", [q, p], [self.crba(q, par, pose)[0]], ["q", "p"], ["M"], opts),
            "c": ca.Function("c", [q, qd, p], [self.coriolis(q, qd, p)], ["q", "qd", "p"], ["c"], opts),
            "g": ca.Function("g", [q, p], [self.gravity_vector(q, p)], ["q", "p"], ["g"], opts),
            "ee": ca.Function("ee", [q, p], [pose.p_ee, pose.R_ee], ["q", "p"], ["p_ee", "R_ee"], opts),
            "J6": ca.Function("J6", [q, p], [self.jacobian(pose)], ["q", "p"], ["J6"], opts),
            "J6dot_qd": ca.Function("J6dot_qd", [q, qd, p], [self.jdot_qd(q, qd, p)], ["q", "qd", "p"],
                                    ["J6dot_qd"], opts),
            "fd": ca.Function("fd", [q, qd, tau, w_ee, p], [self.forward_dynamics(q, qd, tau, p, w_ee)],
                              ["q", "qd", "tau", "w_ee", "p"], ["qdd"], opts),
            "fd_crba": ca.Function("fd_crba", [q, qd, tau, w_ee, p],
                                   [self.forward_dynamics(q, qd, tau, p, w_ee, method="crba")],
                                   ["q", "qd", "tau", "w_ee", "p"], ["qdd"], opts),
            "rnea": ca.Function("rnea", [q, qd, qdd, w_ee, p], [tau_id, base], ["q", "qd", "qdd", "w_ee", "p"],
                                ["tau", "base_wrench"], opts),
            "energy": ca.Function("energy", [q, qd, p], [self.kinetic_energy(q, qd, p), self.potential_energy(q, p)],
                                  ["q", "qd", "p"], ["kinetic", "potential"], opts),
        }


# ----------------------------------------------------------------------------- the EE-rooted RNS model
def _wrench_B_to_A(R, p, F):
    """T F: a wrench at B's origin in B's axes -> at A's origin (pose (R, p) in B) in A's axes."""
    f, n = F
    return R.T @ f, R.T @ (n - cross3(p, f))


def _twist_A_to_B(R, p, V):
    """T^T V = Ad(T_e) V: a twist of A (A's axes, at A's origin) -> B's axes at B's origin."""
    v, w = V
    Rw = R @ w
    return R @ v + cross3(p, Rw), Rw


def rns_terms(arm: RecursiveArm, th, thd, p, base_mass=None):
    """The terms of :class:`~rnsfmu.plant.rns_spatial.SpatialRNSModel` at B at rest (V_A = J theta_dot), from the
    fixed-base recursions (B = the base, world axes).

    With the links' composite inertia Ic_L about B, the CRBA columns F_j = Ic_j S_j (B's frame), B's
    inertia I_B, I_tot = I_B + Ic_L and the spatial Jacobian S (= -J_B): M5 = Tr^T [[I_tot, F], [F^T, M]] Tr,
    Tr = [[T^T, J_B], [0, I]], i.e. M_A = T I_tot T^T, M_Al = T (F - I_tot S), M_l = M - S^T (F - I_tot S) - F^T S;
    the bias and gravity C_A + G_A = T Z, c_l + g_l = b - S^T Z - F^T T^T Jdot_qd, with Z = f_1 - w_g,B -
    I_tot T^T Jdot_qd (f_1: the RNEA base wrench at qdd = 0, w_g,B: B's weight), b = c + g the fixed-base
    bias. K = M_A J + M_Al = T F (the links' momentum map, m0-free). ``base_mass`` replaces m0 (tilde
    option). Returns a dict; "CG_A" = C_A + G_A and "cg_l" = c_l + g_l, "b_N" = b, "M_N" = M.
    """
    n = arm.n
    par = arm.unpack(p)
    if base_mass is not None:
        par["base_mass"] = base_mass
        par["I_base"] = body_inertia(base_mass, par["base_com"], par["base_inertia"])
    pose = arm.pose(th, par)
    b, f1, V, A = arm.rnea_pass(th, thd, None, par, pose)
    M, F, Ic_L = arm.crba(th, par, pose)
    g = par["gravity"]
    # gravity-free acceleration of link n: remove the uniform -g offset (a_k = ... + [-R_k^T g; 0])
    Rn = pose.R[-1]
    A_n = (A[-1][0] + Rn.T @ g, A[-1][1])
    _, Jdqd, V_A = arm.ee_bias(pose, par, [V[-1]], [A_n])
    R_ee, p_ee = pose.R_ee, pose.p_ee
    I_tot = inertia_add(par["I_base"], Ic_L)
    S = [(cross3(pose.o[j], pose.z[j]), pose.z[j]) for j in range(n)]
    G = [sub(split6(F[:, j]), inertia_times(I_tot, S[j])) for j in range(n)]       # F_j - I_tot S_j
    M_Al = ca.horzcat(*[vec6(_wrench_B_to_A(R_ee, p_ee, G[j])) for j in range(n)])
    Fs = [split6(F[:, j]) for j in range(n)]
    M_l = [[0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i, n):
            M_l[i][j] = M_l[j][i] = M[i, j] - dot6(S[i], G[j]) - dot6(Fs[i], S[j])
    M_l = ca.vertcat(*[ca.horzcat(*row) for row in M_l])
    m_A = inertia_to_child(R_ee, p_ee, I_tot)
    M_A = _inertia_matrix(m_A)
    jb = _twist_A_to_B(R_ee, p_ee, split6(Jdqd))
    m0, c0 = par["base_mass"], par["base_com"]
    Z = sub(sub(split6(f1), (m0 * g, cross3(c0, m0 * g))), inertia_times(I_tot, jb))
    CG_A = vec6(_wrench_B_to_A(R_ee, p_ee, Z))
    cg_l = b - ca.vertcat(*[dot6(S[j], Z) + dot6(Fs[j], jb) for j in range(n)])
    K = ca.horzcat(*[vec6(_wrench_B_to_A(R_ee, p_ee, Fs[j])) for j in range(n)])
    J6 = arm.jacobian(pose)
    RT = R_ee.T
    J_A = ca.vertcat(RT @ J6[0:3, :], RT @ J6[3:6, :])
    S_m = ca.horzcat(*[vec6(s) for s in S])
    Z3 = ca.DM.zeros(3, 3)
    Ad = ca.vertcat(ca.horzcat(R_ee, ca.skew(p_ee) @ R_ee), ca.horzcat(Z3, R_ee))
    Ad_inv = ca.vertcat(ca.horzcat(RT, -RT @ ca.skew(p_ee)), ca.horzcat(Z3, RT))
    return {"M_A": M_A, "M_Al": M_Al, "M_l": M_l, "CG_A": CG_A, "cg_l": cg_l, "T": Ad.T, "J_B": -S_m, "J": J_A,
            "J6": J6, "Jdot_qd": Jdqd, "T_inv": Ad_inv.T, "R_ee": R_ee, "p_ee": p_ee, "M_N": M, "b_N": b, "K": K,
            "V_A": V_A, "F": F, "Ic_L": Ic_L, "I_tot": I_tot, "pose": pose, "par": par}


def _inertia_matrix(I):
    """The 6x6 matrix [[m 1, -[h]], [[h], Ib]] of (m, h, Ib)."""
    m, h, Ib = I
    H = ca.skew(h)
    return ca.vertcat(ca.horzcat(m * ca.DM.eye(3), -H), ca.horzcat(H, Ib))


def dM_Al_T_times(arm: RecursiveArm, t, thd, y):
    """(dM_Al/dt)^T y along theta_dot (B at rest), without differentiating the graph.

    M_Al,j = -T I~_j S_j with I~_j = I_B + sum_{k<j} I_k (B's frame) and, with dT/dt = ad(V_A)^T T,
    dI_k/dt = V_k x* I_k - I_k V_k x, dS_j/dt = V_{j-1} x S_j, y^ = T^T y:
      (dM_Al^T y)_j = (V_A x y) . M_Al,j + S_j . (V_{j-1} x* (I~_j y^) - sum_{k<j} w_k),
      w_k = V_k x* (I_k y^) - I_k (V_k x y^),
    accumulated in the links' frames (S_j = [0; a_j] in frame j). ``t`` is the dict of :func:`rns_terms`.
    """
    pose, par = t["pose"], t["par"]
    V, _ = arm.velocities(None, thd, pose)
    R, p_ee = t["R_ee"], t["p_ee"]
    yv = split6(y)
    y_hat = _twist_A_to_B(R, p_ee, yv)                        # in B's frame
    VA = split6(t["V_A"])
    first = vec6(motion_cross_motion(VA, yv))
    H = inertia_times(par["I_base"], y_hat)                   # I~_1 y^, B's frame
    Wsum = (ca.DM.zeros(3), ca.DM.zeros(3))
    yk = y_hat
    out = []
    for j in range(arm.n):
        E, r = pose.E[j], pose.r[j]
        a = ca.DM(arm.axes[j])
        yk = motion_to_child(E, r, yk)                        # y^ in frame j
        H = force_to_child(E, r, H)
        Wsum = force_to_child(E, r, Wsum)
        vj = V[j]
        v_prev = (vj[0], vj[1] - a * thd[j])                  # V_{j-1} in frame j
        term = motion_cross_force(v_prev, H)
        out.append(dot3(a, term[1] - Wsum[1]))
        hj = inertia_times(par["I"][j], yk)
        wj = sub(motion_cross_force(vj, hj), inertia_times(par["I"][j], motion_cross_motion(vj, yk)))
        H, Wsum = add(H, hj), add(Wsum, wj)
    return t["M_Al"].T @ first + ca.vertcat(*out)
