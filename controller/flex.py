"""RNS-C and OS-C for the arm on a flexible base (issue 13; docs/flexible-base.md), as casadi Functions.

The laws of ``controller/laws.py`` with two more measured inputs, the base position ``base_pos`` (p_B, the
displacement of B from its rest position) and velocity ``base_vel`` (V_B), and the option ``base_model``:

* ``base_model`` = 0 (the fixed-base model, what is deployed): the base inputs are ignored; the law is
  ``Controller(arm, kind)``'s, bit for bit (EE from theta alone, B taken at rest);
* ``base_model`` = 1 (the floating-base model, B of mass m0 = the model's ``base.mass``, here m_b):
  the EE in the world frame is p_A = p_B + EE(theta), V_A = V_B + J theta_dot, and the RNS model's
  matrices are taken at that V_A (the Coriolis terms c_l depend on it).

  RNS-C: (10)-(11) are then the exact dynamics with F_B = ``base_force``, the measured force of the world
  on B (the springs' and dampers'): theta_dd_p = M_Al^+ (f_ref n_out - M_A V_dot_ref + F_B - C_A - G_A),
  tau = M_Al^T V_dot_ref + M_l (theta_dd_p + theta_dd_n) + J^T F_B + c_l + g_l (fb_mode is not used).
  With the contact force equal to f_ref n_out the closed loop has V_A_dot = V_dot_ref exactly.
  Null-space terms: (21) ``k_rl``, (23) ``k_null`` as in laws.py, and the base damping ``k_bd``:
  theta_dd_n += k_bd P (J P)^+ r, P = I - M_Al^+ M_Al, D_v = ``base_damping_target``, a null-space
  acceleration (it leaves V_A_dot and the total momentum's rate unchanged) that shapes the arm's force on B,
  R = m0 V_B_dot - F_B (least squares; for 3 joints P (J P)^+ has rank 1). ``bd_mode`` 0: r = D_v V_B / m0,
  which adds -D_v V_B to R (a damper on B, as far as the one null-space direction J P reaches); ``bd_mode`` 1:
  r = a_B0 - (F_B - D_v V_B) / m0 with a_B0 = V_dot_ref - J theta_dd_p - J_dot theta_dot the base acceleration
  without the term, which drives the whole of R towards -D_v V_B (the issue's literal reading; it must also
  cancel the task's own reaction, and in the study the self-motion it needs diverges).

  OS-C: the operational-space law of the floating chain (Khatib/Sentis's underactuated form, in the
  EE-rooted coordinates q5 = (p_A, theta) of the RNS model, where the joint torques enter as S^T tau,
  S = [0 I]): with H = M5^-1, A = H[A, theta] (2 x n: V_A_dot per unit torque), Phi = H[theta, theta]
  (= S M^-1 S^T, the base free), Lambda = (A Phi^-1 A^T)^-1 (the damped 2x2 inverse) and the drift
  d = H[A, :] ([f_ref n_out + F_B; -J^T F_B] - c5 - G5): tau = Phi^-1 A^T Lambda (V_dot_ref - d) +
  (I - Phi^-1 A^T Lambda A)(-Phi^-1 k_null theta_dot). As m0 -> infinity it tends to laws.py's OS-C.

Inputs: those of laws.py (``INPUTS``) with ``base_pos`` and ``base_vel`` after ``base_force``.
"""
from __future__ import annotations

import casadi as ca

from ..plant.description import DescriptionError
from ..plant.parameters import Parameter
from .kinds import check_kind
from .laws import OUTPUTS, Controller
from .linalg import cond_spd2, damped_inv2
from .task import feedback, task_frame

INPUTS = ["theta", "theta_dot", "f_meas", "x_des", "v_des", "a_des", "f_des", "base_force", "base_pos", "base_vel",
          "c", "p"]


def flex_parameters(kind: str) -> list[Parameter]:
    """The flexible-base options appended to ``controller_parameters(kind)``."""
    params = [Parameter("base_model", 1.0, "", "1: the floating-base model (base inputs used, m0 = base.mass); "
                                               "0: the fixed-base model (base inputs ignored)", "Boolean")]
    if kind == "rns":
        params += [Parameter("k_bd", 0.0, "1", "gain of the base-damping null-space acceleration; 1 = on", min=0.0),
                   Parameter("base_damping_target", 200.0, "N.s/m",
                             "D_v of the base-damping term: -D_v V_B is added to the arm's force on the base "
                             "(bd_mode 0) or that force is driven towards it (bd_mode 1)", min=0.0),
                   Parameter("bd_mode", 0.0, "", "base-damping term: 0 adds the damper force -D_v V_B to the "
                                                 "arm's force on B, 1 drives that whole force to -D_v V_B "
                                                 "(diverges: docs/flexible-base.md)", "Boolean")]
    return params


class FlexController(Controller):
    """``Controller`` with the base inputs and the floating-base model (``base_model``)."""

    def __init__(self, arm, kind: str, surface: dict | None = None):
        super().__init__(arm, kind, surface=surface)
        if len(arm.desc.plane) != 2:
            raise DescriptionError(f"arm {arm.desc.name!r}: the flexible-base laws need a planar arm")
        self.fixed_params = list(self.params)
        self.params = self.params + flex_parameters(kind)
        self.names = [p.name for p in self.params]
        self.index = {n: i for i, n in enumerate(self.names)}
        import numpy as np
        self.values = np.array([p.value for p in self.params])

    def symbols(self):
        base = super().symbols()
        c = ca.SX.sym("c", len(self.params))
        return base[:8] + [ca.SX.sym("base_pos", 2), ca.SX.sym("base_vel", 2), c, base[9]]

    def function(self) -> ca.Function:
        args = self.symbols()
        th, thd, f_meas, x_des, v_des, a_des, f_des, base_force, base_pos, base_vel, c, p = args
        nc0 = len(self.fixed_params)
        fixed_law = Controller(self.arm, self.kind).function()
        fixed_out = fixed_law(th, thd, f_meas, x_des, v_des, a_des, f_des, base_force, c[:nc0], p)
        float_out = self._floating(th, thd, f_meas, x_des, v_des, a_des, f_des, base_force, base_pos, base_vel, c, p)
        use = c[self.index["base_model"]] > 0.5
        outs = [ca.if_else(use, a, b) for a, b in zip(float_out, fixed_out)]
        return ca.Function(f"{self.kind}_flex_controller", args, outs, INPUTS, OUTPUTS)

    # ------------------------------------------------------------------ the floating-base model
    def _floating(self, th, thd, f_meas, x_des, v_des, a_des, f_des, F_B, p_B, V_B, c, p):
        cp = {name: c[i] for i, name in enumerate(self.names)}
        arm, plane, n = self.arm, list(self.arm.desc.plane), self.arm.n
        kin = arm.kinematics(th, p)
        J = kin.J6[plane, :]
        pos, vel = p_B + kin.p_ee[plane], V_B + J @ thd
        centre = ca.vertcat(cp["surface.centre_x"], cp["surface.centre_z"])
        frame = task_frame(pos, vel, centre, cp["surface.radius"], cp["surface.convex"], cp["surface.origin_angle"])
        alpha, f_ref = feedback(frame["x"], frame["v"], f_meas, x_des, v_des, a_des, f_des,
                                cp["kp"], cp["kd"], cp["kf"])
        V_dot_ref = frame["t"] * alpha + frame["t_dot_v"]
        f_A = f_ref * frame["n_out"]
        t = self.rns.terms(th, thd, p, V_A=vel)
        M = arm.mass_matrix(th, p, kin)
        mobility = J @ ca.solve(M, J.T)
        M_Al = t["M_Al"]
        eps, lam = cp["damping.threshold"], cp["damping.max"]
        if self.kind == "rns":
            A_inv, factor = damped_inv2(M_Al @ M_Al.T, eps, lam)
            pinv = M_Al.T @ A_inv
            P = ca.DM.eye(n) - pinv @ M_Al
            thdd_p = pinv @ (f_A - t["M_A"] @ V_dot_ref + t["T"] @ F_B - t["C_A"] - t["G_A"])
            thdd_RL = P @ t["dM_Al"].T @ A_inv @ M_Al @ thd                      # (21)
            m0 = p[self.arm.layout.index["base.mass"]]
            a_B0 = V_dot_ref - J @ thdd_p - t["Jdot_qd"]
            D_v = cp["base_damping_target"]
            # bd_mode 0: add -D_v V_B to the arm's force on B; 1: drive that force to -D_v V_B (the whole of it)
            r = ca.if_else(cp["bd_mode"] > 0.5, a_B0 - (F_B - D_v * V_B) / m0, D_v * V_B / m0)
            JP = J @ P
            if n == 3:     # rank 1: (J P)^+ = (J P)^T / |J P|_F^2
                nrm = ca.sumsqr(JP)
                JP_pinv = ca.if_else(nrm > 1e-12, 1, 0) * JP.T / ca.fmax(nrm, 1e-12)
            else:
                JP_pinv = JP.T @ damped_inv2(JP @ JP.T, eps, lam)[0]
            thdd_bd = P @ JP_pinv @ r
            thdd_n = P @ (-cp["k_null"] * thd) + cp["k_rl"] * thdd_RL + cp["k_bd"] * thdd_bd
            tau = M_Al.T @ V_dot_ref + t["M_l"] @ (thdd_p + thdd_n) - t["J_B"].T @ F_B + t["c_l"] + t["g_l"]
            F_used = F_B
        else:
            H = ca.inv(t["M5"])
            A, Phi = H[:2, 2:], H[2:, 2:]
            gen = ca.vertcat(f_A + F_B, t["J_B"].T @ F_B) - t["c5"] - t["G5"]
            drift = H[:2, :] @ gen
            Phi_inv_AT = ca.solve(Phi, A.T)
            Lam, factor = damped_inv2(A @ Phi_inv_AT, eps, lam)
            tau_task = Phi_inv_AT @ Lam @ (V_dot_ref - drift)
            N_T = ca.DM.eye(n) - Phi_inv_AT @ Lam @ A
            tau = tau_task + N_T @ ca.solve(Phi, -cp["k_null"] * thd)
            F_used = ca.DM.zeros(2)
        diagnostics = {
            "cond_mobility": cond_spd2(mobility), "cond_coupling": cond_spd2(M_Al @ M_Al.T),
            "kinetic_energy": 0.5 * ca.dot(thd, M @ thd), "x": frame["x"], "v": frame["v"],
            "force_error": f_des - f_meas, "damping_active": ca.if_else(factor > 0, 1, 0), "damping_factor": factor,
        }
        return [tau] + [diagnostics[k] for k in OUTPUTS[1:-1]] + [F_used]


def build_flex_controller(arm, kind: str) -> ca.Function:
    check_kind(kind)
    return FlexController(arm, kind).function()
