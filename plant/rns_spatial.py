"""The end-effector-rooted floating-base (RNS) model of a spatial arm, the paper's (10)-(11) with V_A in R^6.

The same construction as :class:`~rnsfmu.plant.rns.PlanarRNSModel`, for an arm in space (e.g. the
Panda): the chain is read in reverse, the root A is the EE frame, a free rigid body, and the end-link B
is the base (mass m0 = ``base.mass``, CoM ``base.com_*``, inertia I0 = ``base.i**``), held by the
wrench F_B.

Coordinates and conventions
---------------------------
* V_A = [v_A; w_A] is the twist of frame A expressed in frame A (Pinocchio's LOCAL convention, linear
  first); qd = (V_A, theta_dot) are quasi-velocities (V_A is not the derivative of a coordinate).
* All poses come from ``ArmModel.kinematics``, i.e. they are relative to B's frame: T_k(theta) is the
  pose of link k in B, T_e(theta) = (R_EE, p_EE) the pose of A in B. Every matrix is then a function
  of theta only.
* Body k (links 1..n and B) has the body-frame twist V_k = J_k(theta) qd. With A held still and joint j
  turning, the bodies on the base side of joint j move:
  V_k = Ad(T_k)^-1 (Ad(T_e) V_A - sum_{j>k} S_j theta_dot_j),   S_j = [p_j x z_j; z_j],
  and for B (T_B = identity): v_B = Ad(T_e) V_A - S theta_dot, i.e. T^T = Ad(T_e) and J_B = -S
  (S: the spatial Jacobian of the fixed-base arm at B's origin, in B's frame).
* Kane / virtual power with body-frame spatial inertias I_k (about the body origin):
  M = sum_k J_k^T I_k J_k,  bias = sum_k J_k^T (I_k Jdot_k qd + V_k x* I_k V_k),
  gravity G = -sum_k J_k^T [m_k R_k^T g; c_k x m_k R_k^T g] with B's orientation fixed at the world's
  (so the gravity seen in A's frame is R_EE(theta)^T g).
* (10): M_A V_A_dot + M_Al theta_dd + C_A + G_A = F_A + T F_B,
  (11): M_Al^T V_A_dot + M_l theta_dd + c_l + g_l = tau + J_B^T F_B,
  F_A is the wrench on A at A's origin (the EE point) in A's frame, F_B the wrench on B at B's origin
  in B's frame (= the world while B is held).
* Because V_A is a body-frame twist, the momentum of the whole system about A in A's frame,
  h_A = M_A V_A + M_Al theta_dot, obeys d h_A/dt + V_A x* h_A = (applied wrench); hence
  C_A = dM_A/dt V_A + dM_Al/dt theta_dot + V_A x* h_A (tested). In the planar model M_A is constant and
  V_A does not rotate, which leaves C_A = dM_Al/dt theta_dot.
"""
from __future__ import annotations

import casadi as ca

from .algebra import adjoint, adjoint_inv, cross_force, spatial_inertia
from .dynamics import ArmModel


class SpatialRNSModel:
    """The (6 + n)-coordinate RNS model of a spatial arm (root A = the EE frame, B = the base)."""

    names = ["M_A", "M_Al", "M_l", "C_A", "c_l", "G_A", "g_l", "T", "J_B", "M5", "c5", "G5", "dM_Al",
             "J", "Jdot_qd", "dM_A", "h_A", "T_inv", "R_ee", "p_ee", "M_N", "b_N"]

    def __init__(self, arm: ArmModel):
        self.arm = arm
        self.n = arm.n
        self.d = 6
        self._terms_fn = None

    # ----------------------------------------------------------------- construction
    def _build(self, th, thd, va, p):
        """Symbolic terms at (theta, theta_dot, V_A) for SX symbols ``th``, ``thd``, ``va``, ``p``."""
        arm, n = self.arm, self.n
        kin = arm.kinematics(th, p)
        par = arm.layout.unpack(p)
        g = par["gravity"]
        S = ca.horzcat(*[ca.vertcat(ca.cross(kin.p[j], kin.z[j]), kin.z[j]) for j in range(n)])
        Ad_e = adjoint(kin.R_ee, kin.p_ee)
        Ad_e_inv = adjoint_inv(kin.R_ee, kin.p_ee)
        qd = ca.vertcat(va, thd)
        zero6 = ca.SX.zeros(6, 1)

        # bodies: (J_k (6 x 6+n), spatial inertia, body-frame gravity wrench)
        bodies = []
        for k in range(n):
            Xk = adjoint_inv(kin.R[k], kin.p[k])
            S_after = ca.horzcat(*[zero6 if j <= k else S[:, j] for j in range(n)])
            Jk = Xk @ ca.horzcat(Ad_e, -S_after)
            m, c = par["mass"][k], par["com"][k]
            gk = kin.R[k].T @ g
            bodies.append((Jk, spatial_inertia(m, c, par["inertia"][k]), ca.vertcat(m * gk, ca.cross(c, m * gk))))
        m0, c0 = par["base_mass"], par["base_com"]
        J_Bfull = ca.horzcat(Ad_e, -S)
        bodies.append((J_Bfull, spatial_inertia(m0, c0, par["base_inertia"]),
                       ca.vertcat(m0 * g, ca.cross(c0, m0 * g))))

        d = self.d
        J_A = Ad_e_inv @ S
        Jdot_qd = ca.jtimes(J_A @ thd, th, thd)
        N = ca.vertcat(J_A, ca.SX.eye(n))
        a_N = ca.vertcat(Jdot_qd, ca.SX.zeros(n))
        M = 0
        bias = 0
        G = 0
        M_N = 0          # N^T M N, summed per body (see base_force)
        b_N = 0          # N^T (bias + G + M a_N)
        for k, (Jk, Ik, wg) in enumerate(bodies):
            Vk = Jk @ qd
            ak = ca.jtimes(Vk, th, thd)          # Jdot_k qd (J_k depends on theta only)
            fk = Ik @ ak + cross_force(Vk, Ik @ Vk)
            M = M + Jk.T @ Ik @ Jk
            bias = bias + Jk.T @ fk
            G = G - Jk.T @ wg
            if k < n:                            # B: J_B N = T^T J_A + J_B = 0 identically
                JN = Jk @ N
                M_N = M_N + JN.T @ Ik @ JN
                b_N = b_N + JN.T @ (fk + Ik @ (Jk @ a_N) - wg)
        M_A, M_Al = M[:d, :d], M[:d, d:]
        dM_Al = ca.jtimes(M_Al, th, thd)
        dM_A = ca.jtimes(M_A, th, thd)
        h_A = M_A @ va + M_Al @ thd
        T = Ad_e.T
        T_inv = Ad_e_inv.T
        return dict(zip(self.names, [M_A, M_Al, M[d:, d:], bias[:d], bias[d:], G[:d], G[d:], T, -S, M, bias, G,
                                     dM_Al, J_A, Jdot_qd, dM_A, h_A, T_inv, kin.R_ee, kin.p_ee, M_N, b_N]))

    def _function(self) -> ca.Function:
        if self._terms_fn is None:
            n, d = self.n, self.d
            th, thd = ca.SX.sym("theta", n), ca.SX.sym("theta_dot", n)
            va, p = ca.SX.sym("V_A", d), ca.SX.sym("p", self.arm.np)
            t = self._build(th, thd, va, p)
            self._terms_fn = ca.Function("rns6_terms", [th, thd, va, p], [t[k] for k in self.names],
                                         ["theta", "theta_dot", "V_A", "p"], self.names)
        return self._terms_fn

    # ----------------------------------------------------------------- API
    def terms(self, theta, theta_dot, p, V_A=None):
        """All matrices and vectors of (10)-(11) at (theta, theta_dot), with V_A (default: J theta_dot, B at rest).

        Returns a dict with M_A (6x6), M_Al (6xn), M_l (nxn), C_A, c_l, G_A, g_l, T (6x6), J_B (6xn),
        M5/c5/G5 (the full (6+n) inertia, bias and gravity; named as in the planar model), dM_Al, dM_A
        (time derivatives along theta_dot), J (= J_A, the EE Jacobian in frame A, Pinocchio LOCAL),
        Jdot_qd (= dJ_A/dt theta_dot, the LOCAL spatial EE acceleration at theta_dd = 0), h_A (the
        momentum about A in A's frame), T_inv (= T^-1), R_ee, p_ee (the pose of A in B's frame), and M_N, b_N
        (N^T M5 N and N^T (c5 + G5 + M5 [Jdot_qd; 0]) with N = [J; I], summed body by body without B's
        term, which vanishes identically; used by base_force with B at rest).
        """
        if V_A is None:
            V_A = self._function()(theta, theta_dot, ca.DM.zeros(self.d), p)[self.names.index("J")] @ theta_dot
        out = self._function()(theta, theta_dot, V_A, p)
        return dict(zip(self.names, out))

    def base_force(self, theta, theta_dot, tau, w_A, p):
        """F_B: the Lagrange multiplier of the constraint v_B = 0 (B held), B at rest (V_A = J_A theta_dot).

        ``w_A`` is the wrench on A (at the EE point, in A's frame). The constrained motion is
        qdd = N theta_dd + [Jdot_qd; 0] with N = [J_A; I], and N^T [T; J_B^T] = 0 (because
        T^T J_A + J_B = 0), so theta_dd solves N^T M N theta_dd = N^T ([w_A; tau] - bias - G - M [Jdot_qd; 0]);
        the first block row of (10) then gives F_B = T^-1 (M_A V_A_dot + M_Al theta_dd + C_A + G_A - w_A).
        N^T M N and N^T (bias + G + M [Jdot_qd; 0]) are summed body by body (``M_N``, ``b_N``), in which
        B's term vanishes identically (J_B N = 0) and is left out: forming them from M5 instead cancels
        m0-sized entries and loses about log10(m0) digits (solving the full KKT system loses as many).
        Returns (F_B, theta_dd); F_B is a wrench [force; moment] on B at B's origin in B's frame (the world).
        """
        t = self.terms(theta, theta_dot, p)
        N = ca.vertcat(t["J"], ca.DM.eye(self.n))
        theta_dd = ca.solve(t["M_N"], N.T @ ca.vertcat(w_A, tau) - t["b_N"])
        V_A_dot = t["J"] @ theta_dd + t["Jdot_qd"]
        F_B = t["T_inv"] @ (t["M_A"] @ V_A_dot + t["M_Al"] @ theta_dd + t["C_A"] + t["G_A"] - w_A)
        return F_B, theta_dd

    def functions(self) -> dict[str, ca.Function]:
        n, d = self.n, self.d
        th, thd, tau = ca.SX.sym("theta", n), ca.SX.sym("theta_dot", n), ca.SX.sym("tau", n)
        va, wa, p = ca.SX.sym("V_A", d), ca.SX.sym("w_A", d), ca.SX.sym("p", self.arm.np)
        t = self.terms(th, thd, p, V_A=va)
        F_B, thdd = self.base_force(th, thd, tau, wa, p)
        return {
            "terms": ca.Function("rns6_terms", [th, thd, va, p], [t[k] for k in self.names],
                                 ["theta", "theta_dot", "V_A", "p"], list(self.names)),
            "base_force": ca.Function("rns6_base_force", [th, thd, tau, wa, p], [F_B, thdd],
                                      ["theta", "theta_dot", "tau", "w_A", "p"], ["F_B", "theta_dd"]),
        }
