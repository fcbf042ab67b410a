"""The motion/force control laws RNS-C (32)-(33) and OS-C (5)-(6) as casadi Functions.

Both laws take the same inputs (named, see ``INPUTS``): the measured state theta,
theta_dot, the measured normal force f_meas, the references x_des, v_des, a_des, f_des
(arc length, its rate and acceleration along the surface; normal force), the measured
base force (the plant's ``base_force`` output, for the "delayed" F_B option), the
controller parameter vector ``c`` (``controller_parameters(kind)``, every gain and option)
and the arm parameter vector ``p`` (the model, incl. m0). Changing a gain or an option
needs no new code. Outputs: ``tau`` and the diagnostics (``OUTPUTS``).

Conventions (design page Sec. 5): V_dot_ref = t alpha + t_dot v; the contact force on
the EE is f n_out, so the reference contact force on A is S_f f_ref = f_ref n_out and
OS-C presses with -f_ref n_out.

RNS-C, from (10)-(11) with B at rest (V_A = J theta_dot):
  theta_dd_p = M_Al^+ (f_ref n_out - M_A V_dot_ref + T F_B - C_A - G_A)                (32)
  tau_p      = M_Al^T V_dot_ref + M_l theta_dd_p - J_B^T F_B + c_l + g_l                 (33)
The printed (33) has M_Al^T t alpha in place of M_Al^T V_dot_ref (option ``printed_33``).
Null-space terms: tau += k_rl M_l theta_dd_RL (21, second line) and
tau += M_l (I - G M_Al)(kp_posture (q_posture - theta) - k_null theta_dot) ((23) with an optional posture
stiffness: a posture PD inside the null-space term, G = M_Al^+ or (24); kp_posture = 0 leaves (23) bit for bit). F_B (option ``fb_mode``):
0 consistent -- the Lagrange multiplier of p_B = const under the very torque computed,
with the measured contact force; tau is affine in F_B and F_B in tau, so the 2x2 loop is
solved exactly; 1 delayed -- the measured base force (under the previous torque) minus
m0 g; 2 zero.

OS-C: F_ref = M_e (t alpha + t_dot v) + C_e + G_e - f_ref n_out, tau = J^T F_ref
  + (I - J^T J_M#^T)(-M k_null theta_dot), M_e = (J M^-1 J^T)^-1, C_e = M_e (J M^-1 c -
  Jdot theta_dot), G_e = M_e J M^-1 g, J_M# = M^-1 J^T M_e.

Singularity robustness (docs/conventions.md, "Damped inverses"): every 2x2 inverse that loses rank with J --
(J M^-1 J^T)^-1 (OS-C's M_e), (M_Al M_Al^T)^-1 (M_Al^+ and (21)) and (M_Al M_l^-1 M_Al^T)^-1 ((24)) -- is
(A + lambda^2 I)^-1 with lambda^2 = damping.max a_max (1 - (s / damping.threshold)^2) for s < damping.threshold
and exactly 0 otherwise (s = a_min / a_max = 1 / cond A), so the law is the undamped one, bit for bit, away from
singularities (the studies: s >= 0.015) and finite at them (the stretched arm theta = 0). The consistent-F_B
solve (I - Lambda Gamma) stays regular at the singular poses and needs no damping. Outputs ``damping_active``
(0/1) and ``damping_factor`` (the largest 1 - (s / threshold)^2 among the inverses that act, 0 .. 1).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..plant import ArmModel, PlanarRNSModel
from ..plant.parameters import POSITIVE_LENGTH, Parameter, override
from .kinds import KINDS, check_kind  # noqa: F401 (KINDS: importers read the kinds here too)
from .linalg import cond_spd2, damped_inv2
from .task import feedback, task_frame

INPUTS = ["theta", "theta_dot", "f_meas", "x_des", "v_des", "a_des", "f_des", "base_force", "c", "p"]
OUTPUTS = ["tau", "cond_mobility", "cond_coupling", "kinetic_energy", "x", "v", "force_error", "damping_active",
           "damping_factor", "F_B"]

# Singularity-robust inverses (docs/conventions.md, "Damped inverses"): a 2x2 matrix A = J M^-1 J^T (OS-C) or
# M_Al M_Al^T, M_Al M_l^-1 M_Al^T (RNS-C) is inverted as (A + lambda^2 I)^-1 with
#   lambda^2 = damping.max * a_max * (1 - (s / damping.threshold)^2)  for s < damping.threshold, else exactly 0,
# s = a_min / a_max its eigenvalue ratio (1 / cond). The paper's studies reach cond <= 9.4 and <= 68 (s >= 0.015).
DAMPING_THRESHOLD = 1.0e-3
DAMPING_MAX = 1.0e-3


def controller_parameters(kind: str, centre=(1.41421356, 1.91421356), radius=0.5, convex=False,
                          origin_angle=-math.pi / 2, q_posture=(-math.pi / 12, math.pi / 3, math.pi / 3)
                          ) -> list[Parameter]:
    """The controller's own parameters (not the arm's), in the order of the vector ``c``.

    ``centre``, ``radius`` and ``convex`` are the defaults of the controller's surface model; the FMU specs pass the
    plant's own values (``Controller(arm, kind, surface=...)``), so the two agree to the last digit. ``q_posture``:
    the default posture of RNS-C's posture PD (``Controller`` passes the arm's q0)."""
    check_kind(kind)
    params = [
        Parameter("kp", 100.0, "1/s2", "position gain of the motion feedback (35)", min=0.0),
        Parameter("kd", 10.0, "1/s", "velocity gain of the motion feedback (35)", min=0.0),
        Parameter("kf", 5.0, "1", "force gain of the force feedback (36)", min=0.0),
        Parameter("k_null", 0.0, "1/s", "null-space joint damping K = k_null I: (23) for RNS-C, (6) for OS-C",
                  min=0.0),
    ]
    if kind == "rns":
        params += [
            Parameter("k_rl", 0.0, "1", "gain of the reactionless integrability acceleration (21); 1 = on", min=0.0),
            Parameter("fb_mode", 0.0, "", "F_B: 0 consistent (Lagrange multiplier under this torque), "
                                          "1 delayed (measured base force), 2 zero", "Integer", min=0, max=2),
            Parameter("printed_33", 0.0, "", "1: the printed (33), without M_Al^T S_dot_v v (diverges)", "Boolean"),
            Parameter("tilde_without_base", 0.0, "", "1: read the tilde matrices of (34) without the base "
                                                     "link (m0 irrelevant)", "Boolean"),
            Parameter("dyn_consistent", 0.0, "", "1: the dynamically consistent inverse (24) in place of "
                                                 "M_Al^+", "Boolean"),
            Parameter("kp_posture", 0.0, "1/s2", "gain of the posture PD in the null-space term (0: off; its "
                      "damping is k_null)", min=0.0),
        ]
        params += [Parameter(f"q_posture[{k}]", float(q), "rad", f"posture of joint {k} the null-space PD pulls to")
                   for k, q in enumerate(q_posture, start=1)]
    params += [
        Parameter("damping.threshold", DAMPING_THRESHOLD, "1",
                  "eigenvalue ratio (1/cond) of an inverted 2x2 matrix (J M^-1 J^T; M_Al M_Al^T, M_Al M_l^-1 "
                  "M_Al^T) below which its damped inverse acts; 0: never", min=0.0, max=1.0),
        Parameter("damping.max", DAMPING_MAX, "1",
                  "damping lambda^2 at the singularity, relative to the matrix's largest eigenvalue", min=0.0,
                  max=1.0),
    ]
    params += [
        Parameter("surface.centre_x", centre[0], "m", "centre of the circular surface, world x"),
        Parameter("surface.centre_z", centre[1], "m", "centre of the circular surface, world z"),
        Parameter("surface.radius", radius, "m", "radius of the circular surface", min=POSITIVE_LENGTH),
        Parameter("surface.convex", float(convex), "", "1: convex dome, 0: concave bowl", "Boolean"),
        Parameter("surface.origin_angle", origin_angle, "rad",
                  "angle of (p - c) at the arc's start point (x = 0); -pi/2 for the bowl's bottom"),
    ]
    return params


class Controller:
    """Builds the casadi Function of one law for a planar arm model."""

    def __init__(self, arm: ArmModel, kind: str, surface: dict | None = None):
        """``surface``: defaults of the surface model (``centre``, ``radius``, ``convex``), usually the plant's."""
        check_kind(kind)
        self.arm, self.kind = arm, kind
        self.rns = PlanarRNSModel(arm)
        q0 = arm.desc.q0 if arm.desc.q0 is not None else np.zeros(arm.n)
        self.params = controller_parameters(kind, **(surface or {}), q_posture=tuple(float(q) for q in q0))
        self.names = [p.name for p in self.params]
        self.index = {n: i for i, n in enumerate(self.names)}
        self.values = np.array([p.value for p in self.params])

    def vector(self, **overrides) -> np.ndarray:
        return override(self.params, overrides, f"{self.kind} controller")

    def symbols(self):
        n = self.arm.n
        return [ca.SX.sym("theta", n), ca.SX.sym("theta_dot", n), ca.SX.sym("f_meas"), ca.SX.sym("x_des"),
                ca.SX.sym("v_des"), ca.SX.sym("a_des"), ca.SX.sym("f_des"), ca.SX.sym("base_force", 2),
                ca.SX.sym("c", len(self.params)), ca.SX.sym("p", self.arm.np)]

    def function(self) -> ca.Function:
        args = self.symbols()
        th, thd, f_meas, x_des, v_des, a_des, f_des, base_force, c, p = args
        cp = {name: c[i] for i, name in enumerate(self.names)}
        arm, plane = self.arm, list(self.arm.desc.plane)
        kin = arm.kinematics(th, p)
        J = kin.J6[plane, :]
        pos, vel = kin.p_ee[plane], J @ thd
        centre = ca.vertcat(cp["surface.centre_x"], cp["surface.centre_z"])
        frame = task_frame(pos, vel, centre, cp["surface.radius"], cp["surface.convex"], cp["surface.origin_angle"])
        alpha, f_ref = feedback(frame["x"], frame["v"], f_meas, x_des, v_des, a_des, f_des,
                                cp["kp"], cp["kd"], cp["kf"])
        V_dot_ref = frame["t"] * alpha + frame["t_dot_v"]
        M = arm.mass_matrix(th, p, kin)
        Minv_JT = ca.solve(M, J.T)
        mobility = J @ Minv_JT
        if self.kind == "rns":   # the tilde matrices: with the base (default) or, as an option, without it
            i_m0 = self.arm.layout.index["base.mass"]
            p_t = ca.vertcat(p[:i_m0], p[i_m0] * (1 - cp["tilde_without_base"]), p[i_m0 + 1:])
        else:
            p_t = p
        t = self.rns.terms(th, thd, p_t)
        M_Al = t["M_Al"]
        diagnostics = {
            "cond_mobility": cond_spd2(mobility),
            "cond_coupling": cond_spd2(M_Al @ M_Al.T),
            "kinetic_energy": 0.5 * ca.dot(thd, M @ thd),
            "x": frame["x"], "v": frame["v"], "force_error": f_des - f_meas,
        }
        if self.kind == "os":
            tau, F_B, factor = self._os(th, thd, p, kin, J, M, Minv_JT, mobility, V_dot_ref, f_ref, frame, cp)
        else:
            tau, F_B, factor = self._rns(th, thd, t, p_t, V_dot_ref, f_ref, f_meas, frame, alpha, base_force, cp)
        diagnostics["damping_active"] = ca.if_else(factor > 0, 1, 0)
        diagnostics["damping_factor"] = factor
        outs = [tau] + [diagnostics[k] for k in OUTPUTS[1:-1]] + [F_B]
        return ca.Function(f"{self.kind}_controller", args, outs, INPUTS, OUTPUTS)

    def _os(self, th, thd, p, kin, J, M, Minv_JT, mobility, V_dot_ref, f_ref, frame, cp):
        arm = self.arm
        M_e, factor = damped_inv2(mobility, cp["damping.threshold"], cp["damping.max"])
        c = arm.coriolis(th, thd, p)
        g = arm.gravity_vector(th, p, kin)
        Jdot_qd = arm.jdot_qd(th, thd, p, kin)[list(arm.desc.plane)]
        C_e = M_e @ (Minv_JT.T @ c - Jdot_qd)
        G_e = M_e @ (Minv_JT.T @ g)
        F_ref = M_e @ V_dot_ref + C_e + G_e - f_ref * frame["n_out"]
        J_M = Minv_JT @ M_e                                   # inertia-weighted inverse J_M#
        n = arm.n
        tau = J.T @ F_ref + (ca.DM.eye(n) - J.T @ J_M.T) @ (-M @ (cp["k_null"] * thd))
        return tau, ca.DM.zeros(2), factor

    def _rns(self, th, thd, t, p_t, V_dot_ref, f_ref, f_meas, frame, alpha, base_force, cp):
        n = self.arm.n
        M_A, M_Al, M_l, T, J_B = t["M_A"], t["M_Al"], t["M_l"], t["T"], t["J_B"]
        eps, lam = cp["damping.threshold"], cp["damping.max"]
        A_inv, factor_A = damped_inv2(M_Al @ M_Al.T, eps, lam)     # damped (M_Al M_Al^T)^-1
        pinv = M_Al.T @ A_inv
        Ml_inv_AlT = ca.solve(M_l, M_Al.T)
        B_inv, factor_B = damped_inv2(M_Al @ Ml_inv_AlT, eps, lam)
        dyn_inv = Ml_inv_AlT @ B_inv                           # (24)
        dyn = cp["dyn_consistent"] > 0.5
        G_inv = ca.if_else(dyn, dyn_inv, pinv)
        # the damping of the inverses that act: G_inv's, and M_Al^+'s in (21) when k_rl != 0
        factor = ca.if_else(dyn, ca.fmax(factor_B, ca.if_else(cp["k_rl"] != 0, factor_A, 0)), factor_A)
        P_null = ca.DM.eye(n) - G_inv @ M_Al
        # null-space accelerations: (23) damping, (21) reactionless integrability (uses M_Al^+)
        thdd_RL = (ca.DM.eye(n) - pinv @ M_Al) @ t["dM_Al"].T @ A_inv @ M_Al @ thd
        q_post = ca.vertcat(*[cp[f"q_posture[{k}]"] for k in range(1, n + 1)])
        thdd_n = P_null @ (-cp["k_null"] * thd + cp["kp_posture"] * (q_post - th)) + cp["k_rl"] * thdd_RL
        motion = ca.if_else(cp["printed_33"] > 0.5, frame["t"] * alpha, V_dot_ref)
        f_A = f_ref * frame["n_out"]
        # tau(F_B) = tau0 + Gamma F_B
        thdd0 = G_inv @ (f_A - M_A @ V_dot_ref - t["C_A"] - t["G_A"])
        tau0 = M_Al.T @ motion + M_l @ (thdd0 + thdd_n) + t["c_l"] + t["g_l"]
        Gamma = M_l @ G_inv @ T - J_B.T
        # F_B(tau) = F0 + Lambda tau: the multiplier with the measured contact force, B at rest
        tau_s = ca.SX.sym("tau_s", n)
        F_B_of_tau, _ = self.rns.base_force_from_terms(t, tau_s, f_meas * frame["n_out"])
        Lam = ca.jacobian(F_B_of_tau, tau_s)
        F0 = ca.substitute(F_B_of_tau, tau_s, ca.DM.zeros(n))
        F_cons = ca.solve(ca.DM.eye(2) - Lam @ Gamma, F0 + Lam @ tau0)
        g_plane = p_t[[self.arm.layout.index[f"gravity_{'xyz'[a]}"] for a in self.arm.desc.plane]]
        F_del = base_force - p_t[self.arm.layout.index["base.mass"]] * g_plane
        mode = cp["fb_mode"]
        F_B = ca.if_else(mode < 0.5, F_cons, ca.if_else(mode < 1.5, F_del, ca.DM.zeros(2)))
        tau = tau0 + Gamma @ F_B
        return tau, F_B, factor


def build_controller(arm: ArmModel, kind: str) -> ca.Function:
    """The casadi Function of law ``kind`` ('rns' or 'os') for the planar arm ``arm``."""
    return Controller(arm, kind).function()
