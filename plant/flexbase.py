"""The planar arm on a flexible base: the base link B translates in the arm's plane, tied to the world by springs.

Issue 13 (docs/flexible-base.md). The paper's planar arm (``PlantSystem``'s arm and surface) stands on a base
link B of mass m_b (the arm's ``base.mass``, which is also m0 of the controller's RNS model) that moves in the
arm's plane by translation only (its orientation held, as the planar RNS model assumes), tied to the world by
a spring ``base.stiffness`` K_b and a damper ``base.damping`` D_b along each plane axis. The surface stays fixed
to the world.

Generalised coordinates q_f = (p_B, theta): p_B the displacement of B (= of joint 1's origin) from its rest
position, world plane axes; theta the arm's relative joint angles. State x = [p_B; theta; V_B; theta_dot].
With the fixed-base model of ``plant/dynamics.py`` (M, c, g, the CoM Jacobians Jc_k and the EE Jacobian J, all
independent of p_B since B only translates), C(theta) = sum_k m_k Jc_k (plane rows) and m = m_b + sum_k m_k:

    [ m I    C ] [V_B_dot  ]   [ C_dot theta_dot - m g   ]   [ F_S + F_E       ]
    [ C^T    M ] [theta_dd ] + [ c(theta, theta_dot) + g ] = [ tau + J^T F_E   ]

(Lagrange: the V_B-theta cross terms of the Coriolis vector cancel, d/dt(C^T) V_B = d/dtheta(V_B^T C theta_dot)),
F_S = -K_b p_B - D_b V_B the spring-damper force of the world on B, F_E the contact force on the EE, EE (world)
= p_B + EE(theta). Outputs add to the fixed plant's: ``base_pos``, ``base_vel``, ``spring_force`` (F_S) and
``base_energy`` (1/2 m_b |V_B|^2 + 1/2 K_b |p_B|^2); ``base_force`` stays the force of B on link 1,
f_1 = m_arm (V_B_dot - g) + C theta_dd + C_dot theta_dot - F_E; ``kinetic_energy`` is the whole system's.
"""
from __future__ import annotations

import casadi as ca

from .description import ArmDescription
from .parameters import POSITIVE_STIFFNESS, Parameter
from .system import PlantSystem, rk4_step

BASE_STIFFNESS = 3.0e4     # N/m, the K_b
BASE_DAMPING = 50.0        # N s/m, the D_b


def base_parameters(stiffness=BASE_STIFFNESS, damping=BASE_DAMPING) -> list[Parameter]:
    return [Parameter("base.stiffness", stiffness, "N/m", "spring constant K_b tying the base to the world, "
                      "each plane axis", min=POSITIVE_STIFFNESS),
            Parameter("base.damping", damping, "N.s/m", "damper constant D_b between the base and the world, "
                      "each plane axis", min=0.0)]


class FlexBasePlant(PlantSystem):
    """The arm plus the surface on a base that translates in the plane (2 DOF); ``params``: arm, surface, base."""

    def __init__(self, desc: ArmDescription, base_stiffness=BASE_STIFFNESS, base_damping=BASE_DAMPING,
                 **environment):
        super().__init__(desc, **environment)
        self.nb = len(self.plane)
        self._set_parameters(self.env_params + base_parameters(base_stiffness, base_damping))
        self.nx = 2 * (self.nb + self.n)

    # ------------------------------------------------------------------ pieces
    def base_spring(self, q):
        p, env = self.split(q)
        return env[-2], env[-1]

    def unpack(self, x):
        """(p_B, theta, V_B, theta_dot) of the state x = [p_B; theta; V_B; theta_dot]."""
        nb, n = self.nb, self.n
        return x[:nb], x[nb:nb + n], x[nb + n:2 * nb + n], x[2 * nb + n:]

    def terms(self, theta, theta_dot, p, kin=None):
        """M_f, the bias b_f (Coriolis and gravity), J, C and C_dot theta_dot at (theta, theta_dot); numeric p allowed."""
        arm, pl = self.arm, self.plane
        kin = kin or arm.kinematics(theta, p)
        par = arm.layout.unpack(p)
        C = sum(par["mass"][k] * kin.J_com[k][pl, :] for k in range(self.n))
        m_arm = sum(par["mass"])
        m = m_arm + par["base_mass"]
        M = arm.mass_matrix(theta, p, kin)
        Cdot_qd = ca.jtimes(C @ theta_dot, theta, theta_dot)
        g_pl = par["gravity"][pl]
        M_f = ca.vertcat(ca.horzcat(m * ca.DM.eye(self.nb), C), ca.horzcat(C.T, M))
        b_f = ca.vertcat(Cdot_qd - m * g_pl, arm.coriolis(theta, theta_dot, p) + arm.gravity_vector(theta, p, kin))
        return {"M_f": M_f, "b_f": b_f, "C": C, "Cdot_qd": Cdot_qd, "J": kin.J6[pl, :], "kin": kin,
                "m_arm": m_arm, "m": m, "g": g_pl, "M": M}

    def _contact_world(self, p_B, theta, V_B, theta_dot, q, kin):
        p, env = self.split(q)
        J = kin.J6[self.plane, :]
        pos = p_B + kin.p_ee[self.plane]
        vel = V_B + J @ theta_dot
        from .contact import surface_contact
        c = surface_contact(pos, vel, env[0:2], env[2], env[3], env[4], env[5], env[6])
        return c, pos, vel

    def _accelerations(self, x, tau, q, f_ext=None):
        """(V_B_dot, theta_dd, everything else) under tau; f_ext: the force on the EE (default: the contact's)."""
        p_B, theta, V_B, theta_dot = self.unpack(x)
        p, _ = self.split(q)
        K, D = self.base_spring(q)
        t = self.terms(theta, theta_dot, p)
        c, pos, vel = self._contact_world(p_B, theta, V_B, theta_dot, q, t["kin"])
        F_E = c["force"] if f_ext is None else f_ext
        F_S = -K * p_B - D * V_B
        rhs = ca.vertcat(F_S + F_E, tau + t["J"].T @ F_E) - t["b_f"]
        acc = ca.solve(t["M_f"], rhs)
        return acc[:self.nb], acc[self.nb:], {"t": t, "c": c, "pos": pos, "vel": vel, "F_S": F_S, "F_E": F_E}

    def ode(self, x, tau, q):
        _, _, V_B, theta_dot = self.unpack(x)
        a_B, thdd, _ = self._accelerations(x, tau, q)
        return ca.vertcat(V_B, theta_dot, a_B, thdd)

    def functions(self) -> dict[str, ca.Function]:
        if self._functions is not None:
            return self._functions
        n, nb = self.n, self.nb
        x, tau = ca.SX.sym("x", self.nx), ca.SX.sym("tau", n)
        q, h, f_ext = ca.SX.sym("q", self.nq), ca.SX.sym("h"), ca.SX.sym("f_ext", nb)
        ode = ca.Function("flex_plant_ode", [x, tau, q], [self.ode(x, tau, q)], ["x", "tau", "q"], ["x_dot"])
        rk4 = ca.Function("flex_plant_rk4", [x, tau, q, h], [rk4_step(ode, x, tau, q, h)], ["x", "tau", "q", "h"],
                          ["x_next"])
        a_B, thdd, _ = self._accelerations(x, tau, q, f_ext)
        accel = ca.Function("flex_plant_accel", [x, tau, f_ext, q], [a_B, thdd], ["x", "tau", "f_ext", "q"],
                            ["V_B_dot", "theta_dd"])
        p_B, theta, V_B, theta_dot = self.unpack(x)
        p, _ = self.split(q)
        K, _ = self.base_spring(q)
        a_B, thdd, e = self._accelerations(x, tau, q)
        t = e["t"]
        f_1 = t["m_arm"] * (a_B - t["g"]) + t["C"] @ thdd + t["Cdot_qd"] - e["F_E"]
        qd_f = ca.vertcat(V_B, theta_dot)
        ke = 0.5 * ca.dot(qd_f, t["M_f"] @ qd_f)
        m_b = self.arm.layout.unpack(p)["base_mass"]
        base_energy = 0.5 * m_b * ca.dot(V_B, V_B) + 0.5 * K * ca.dot(p_B, p_B)
        names = ["theta", "theta_dot", "ee_pos", "ee_vel", "f_normal", "f_contact", "base_force", "kinetic_energy",
                 "penetration", "base_pos", "base_vel", "spring_force", "base_energy"]
        outputs = ca.Function(
            "flex_plant_outputs", [x, tau, q],
            [theta, theta_dot, e["pos"], e["vel"], e["c"]["f"], e["c"]["force"], f_1, ke, e["c"]["delta"], p_B, V_B,
             e["F_S"], base_energy], ["x", "tau", "q"], names)
        self._functions = {"ode": ode, "rk4": rk4, "outputs": outputs, "accel": accel}
        return self._functions
