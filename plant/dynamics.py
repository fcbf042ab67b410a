"""Fixed-base dynamics of a serial arm as CasADi SX expressions.

All vectors are in the world frame. Spatial quantities are ordered [linear; angular]
(as in Pinocchio): the EE twist is J6 @ qd = [v_EE; omega], a wrench is [force; moment].
Equation of motion:  M(q) qdd + c(q, qd) + g(q) = tau + J6^T w_ext,
with w_ext the wrench the environment applies at the EE point.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .description import ArmDescription
from .parameters import ParameterLayout


def axis_rotation(axis: np.ndarray, angle):
    """Rotation by ``angle`` about the constant unit ``axis`` (Rodrigues)."""
    k = ca.DM(np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]))
    return ca.DM.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * (k @ k)


@dataclass
class Kinematics:
    """Positions, orientations and Jacobians of every body at one configuration."""

    R: list          # world orientation of body k (k = 0..n-1 for links 1..n)
    p: list          # world position of joint k's origin
    z: list          # world joint axis
    com: list        # world CoM of link k
    p_ee: ca.SX
    R_ee: ca.SX
    J_com: list      # 3xn CoM Jacobian of link k
    J_w: list        # 3xn angular Jacobian of link k
    J6: ca.SX        # 6xn EE Jacobian [v; w] at the EE point


class ArmModel:
    """CasADi model of an arm description, with the model parameters as a symbolic vector.

    Methods take symbolic (or numeric) ``q``, ``qd``, ``p`` and return expressions; the
    ``functions()`` dict wraps them as named ``casadi.Function`` objects.
    """

    def __init__(self, desc: ArmDescription):
        self.desc = desc
        self.n = desc.n
        self.layout = ParameterLayout(desc)
        self.np = len(self.layout)

    # ----------------------------------------------------------------- kinematics
    def kinematics(self, q, p) -> Kinematics:
        par = self.layout.unpack(p)
        R_prev, p_prev = ca.DM.eye(3), ca.DM.zeros(3)
        Rs, ps, zs, coms = [], [], [], []
        for k, joint in enumerate(self.desc.joints):
            pk = p_prev + R_prev @ par["origin"][k]
            R_joint = R_prev @ ca.DM(joint.origin_rot)
            zk = R_joint @ ca.DM(joint.axis)
            Rk = R_joint @ axis_rotation(joint.axis, q[k])
            Rs.append(Rk), ps.append(pk), zs.append(zk), coms.append(pk + Rk @ par["com"][k])
            R_prev, p_prev = Rk, pk
        p_ee = p_prev + R_prev @ par["ee"]
        R_ee = R_prev @ ca.DM(self.desc.ee_rot)
        n = self.n

        def point_jacobian(point, upto):
            cols = [ca.cross(zs[j], point - ps[j]) if j <= upto else ca.SX.zeros(3) for j in range(n)]
            return ca.horzcat(*cols)

        def angular_jacobian(upto):
            return ca.horzcat(*[zs[j] if j <= upto else ca.SX.zeros(3) for j in range(n)])

        J_com = [point_jacobian(coms[k], k) for k in range(n)]
        J_w = [angular_jacobian(k) for k in range(n)]
        J6 = ca.vertcat(point_jacobian(p_ee, n - 1), angular_jacobian(n - 1))
        return Kinematics(Rs, ps, zs, coms, p_ee, R_ee, J_com, J_w, J6)

    # ----------------------------------------------------------------- dynamics
    def mass_matrix(self, q, p, kin: Kinematics | None = None):
        """Joint-space inertia M = sum_k m_k Jc_k^T Jc_k + Jw_k^T (R_k I_k R_k^T) Jw_k."""
        kin = kin or self.kinematics(q, p)
        par = self.layout.unpack(p)
        M = 0
        for k in range(self.n):
            Iw = kin.R[k] @ par["inertia"][k] @ kin.R[k].T
            M = M + par["mass"][k] * (kin.J_com[k].T @ kin.J_com[k]) + kin.J_w[k].T @ Iw @ kin.J_w[k]
        return M

    def gravity_vector(self, q, p, kin: Kinematics | None = None):
        """g(q) = -sum_k Jc_k^T m_k g_vec (the generalised gravity force, moved to the left side)."""
        kin = kin or self.kinematics(q, p)
        par = self.layout.unpack(p)
        g = 0
        for k in range(self.n):
            g = g - kin.J_com[k].T @ (par["mass"][k] * par["gravity"])
        return g

    def rnea(self, q, qd, qdd, p, wrench_ee=None, gravity=True):
        """Recursive Newton-Euler: (tau, base wrench).

        ``wrench_ee`` is the [force; moment] the environment applies at the EE point (world
        frame). The base wrench is the [force; moment about the world origin] that the base
        exerts on link 1, i.e. what holds the arm (its negative acts on the base).
        """
        kin = self.kinematics(q, p)
        par = self.layout.unpack(p)
        n = self.n
        w = ca.SX.zeros(3) if isinstance(q, ca.SX) else ca.DM.zeros(3)
        dw = 0 * w
        a = -par["gravity"] if gravity else 0 * w   # acceleration of joint-1 origin (gravity trick)
        forces, moments = [], []
        p_prev = kin.p[0]
        for k in range(n):
            d = kin.p[k] - p_prev
            a = a + ca.cross(dw, d) + ca.cross(w, ca.cross(w, d))
            zk = kin.z[k]
            dw = dw + zk * qdd[k] + ca.cross(w, zk * qd[k])
            w = w + zk * qd[k]
            rc = kin.com[k] - kin.p[k]
            ac = a + ca.cross(dw, rc) + ca.cross(w, ca.cross(w, rc))
            Iw = kin.R[k] @ par["inertia"][k] @ kin.R[k].T
            forces.append(par["mass"][k] * ac)
            moments.append(Iw @ dw + ca.cross(w, Iw @ w))    # about the CoM
            p_prev = kin.p[k]
        tau = [None] * n
        f_next, n_next, p_next = 0 * w, 0 * w, kin.p_ee
        if wrench_ee is not None:
            f_next, n_next = -wrench_ee[0:3], -wrench_ee[3:6]
        for k in reversed(range(n)):
            f_k = forces[k] + f_next
            n_k = moments[k] + n_next + ca.cross(p_next - kin.p[k], f_next) + ca.cross(kin.com[k] - kin.p[k],
                                                                                      forces[k])
            tau[k] = ca.dot(kin.z[k], n_k)
            f_next, n_next, p_next = f_k, n_k, kin.p[k]
        base = ca.vertcat(f_next, n_next + ca.cross(kin.p[0], f_next))
        return ca.vertcat(*tau), base

    def coriolis(self, q, qd, p):
        """c(q, qd): the Coriolis/centrifugal torques (RNEA with qdd = 0 and no gravity)."""
        tau, _ = self.rnea(q, qd, 0 * qd, p, gravity=False)
        return tau

    def jdot_qd(self, q, qd, p, kin: Kinematics | None = None):
        """d/dt(J6) qd: the EE bias acceleration [a_EE; dw] at zero qdd."""
        kin = kin or self.kinematics(q, p)
        V = kin.J6 @ qd
        return ca.jtimes(V, q, qd)

    def forward_dynamics(self, q, qd, tau, p, wrench_ee=None, kin: Kinematics | None = None):
        kin = kin or self.kinematics(q, p)
        rhs = tau - self.coriolis(q, qd, p) - self.gravity_vector(q, p, kin)
        if wrench_ee is not None:
            rhs = rhs + kin.J6.T @ wrench_ee
        return ca.solve(self.mass_matrix(q, p, kin), rhs)

    def kinetic_energy(self, q, qd, p, kin: Kinematics | None = None):
        return 0.5 * ca.dot(qd, self.mass_matrix(q, p, kin) @ qd)

    def potential_energy(self, q, p, kin: Kinematics | None = None):
        kin = kin or self.kinematics(q, p)
        par = self.layout.unpack(p)
        return -sum(par["mass"][k] * ca.dot(par["gravity"], kin.com[k]) for k in range(self.n))

    # ----------------------------------------------------------------- functions
    def symbols(self):
        n = self.n
        return (ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("qdd", n), ca.SX.sym("tau", n),
                ca.SX.sym("w_ee", 6), ca.SX.sym("p", self.np))

    def functions(self) -> dict[str, ca.Function]:
        """Named casadi Functions of the fixed-base model (inputs named q, qd, qdd, tau, w_ee, p)."""
        q, qd, qdd, tau, w_ee, p = self.symbols()
        kin = self.kinematics(q, p)
        tau_id, base = self.rnea(q, qd, qdd, p, w_ee)
        f = {
            "M": ca.Function("M", [q, p], [self.mass_matrix(q, p, kin)], ["q", "p"], ["M"]),
            "c": ca.Function("c", [q, qd, p], [self.coriolis(q, qd, p)], ["q", "qd", "p"], ["c"]),
            "g": ca.Function("g", [q, p], [self.gravity_vector(q, p, kin)], ["q", "p"], ["g"]),
            "ee": ca.Function("ee", [q, p], [kin.p_ee, kin.R_ee], ["q", "p"], ["p_ee", "R_ee"]),
            "J6": ca.Function("J6", [q, p], [kin.J6], ["q", "p"], ["J6"]),
            "J6dot_qd": ca.Function("J6dot_qd", [q, qd, p], [self.jdot_qd(q, qd, p, kin)],
                                    ["q", "qd", "p"], ["J6dot_qd"]),
            "fd": ca.Function("fd", [q, qd, tau, w_ee, p], [self.forward_dynamics(q, qd, tau, p, w_ee, kin)],
                              ["q", "qd", "tau", "w_ee", "p"], ["qdd"]),
            "rnea": ca.Function("rnea", [q, qd, qdd, w_ee, p], [tau_id, base],
                                ["q", "qd", "qdd", "w_ee", "p"], ["tau", "base_wrench"]),
            "energy": ca.Function("energy", [q, qd, p], [self.kinetic_energy(q, qd, p, kin),
                                                         self.potential_energy(q, p, kin)],
                                  ["q", "qd", "p"], ["kinetic", "potential"]),
        }
        return f
