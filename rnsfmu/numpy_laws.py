"""A plain numpy implementation of RNS-C and OS-C for the paper's planar arm.

Written on purpose independently of the CasADi code (its own planar kinematics and
Kane-form dynamics for links whose CoM lies on the link axis), for two uses: the
benchmark's "numpy" row, and a cross-check of the CasADi laws (tests/test_numpy_laws.py).
Only the default reading is implemented (M_Al^+, printed_33 = tilde_without_base = 0);
F_B consistent, delayed or zero, and the null-space terms (21), (23) and (6) are, and so are the damped
(singularity-robust) inverses of J M^-1 J^T and M_Al M_Al^T (``damping``: threshold, max).
"""
from __future__ import annotations

import numpy as np


class PlanarArm:
    """Planar chain of links along their x axes: lengths l, CoM distances a, masses m, inertias I (about CoM)."""

    def __init__(self, lengths, com, masses, inertias, m0):
        self.l, self.a = np.asarray(lengths, float), np.asarray(com, float)
        self.m, self.I = np.asarray(masses, float), np.asarray(inertias, float)
        self.m0 = float(m0)
        self.n = len(self.l)

    def terms(self, theta, theta_dot):
        n, l, a = self.n, self.l, self.a
        phi = np.cumsum(theta)
        phid = np.cumsum(theta_dot)
        e = np.stack([np.cos(phi), np.sin(phi)], axis=1)          # link directions
        eperp = np.stack([-np.sin(phi), np.cos(phi)], axis=1)
        joints = np.vstack([np.zeros(2), np.cumsum(l[:, None] * e, axis=0)])   # p_1 .. p_{n+1} (EE)
        vj = np.vstack([np.zeros(2), np.cumsum((l * phid)[:, None] * eperp, axis=0)])
        coms = joints[:-1] + a[:, None] * e
        vcom = vj[:-1] + (a * phid)[:, None] * eperp

        def jac(point, vpoint, k):
            """Jacobian of a point on link k (0-based) and its time derivative."""
            Jp, Jpd = np.zeros((2, n)), np.zeros((2, n))
            for j in range(k + 1):
                r, rd = point - joints[j], vpoint - vj[j]
                Jp[:, j] = [-r[1], r[0]]
                Jpd[:, j] = [-rd[1], rd[0]]
            return Jp, Jpd

        J, Jd = jac(joints[-1], vj[-1], n - 1)
        Jc, Jcd = zip(*(jac(coms[k], vcom[k], k) for k in range(n)))
        Jw = [np.r_[np.ones(k + 1), np.zeros(n - k - 1)] for k in range(n)]
        M = sum(self.m[k] * Jc[k].T @ Jc[k] + self.I[k] * np.outer(Jw[k], Jw[k]) for k in range(n))
        c = sum(self.m[k] * Jc[k].T @ (Jcd[k] @ theta_dot) for k in range(n))
        R = [Jc[k] - J for k in range(n)]
        Rd = [Jcd[k] - Jd for k in range(n)]
        M_A = (self.m.sum() + self.m0) * np.eye(2)
        M_Al = sum(self.m[k] * R[k] for k in range(n)) - self.m0 * J
        dM_Al = sum(self.m[k] * Rd[k] for k in range(n)) - self.m0 * Jd
        M_l = sum(self.m[k] * R[k].T @ R[k] + self.I[k] * np.outer(Jw[k], Jw[k]) for k in range(n)) \
            + self.m0 * J.T @ J
        c_l = sum(self.m[k] * R[k].T @ (Rd[k] @ theta_dot) for k in range(n)) + self.m0 * J.T @ (Jd @ theta_dot)
        return dict(ee=joints[-1], J=J, Jd_qd=Jd @ theta_dot, M=M, c=c, M_A=M_A, M_Al=M_Al, dM_Al=dM_Al,
                    M_l=M_l, C_A=dM_Al @ theta_dot, c_l=c_l)


def task(ee, ee_vel, centre, radius, origin_angle, convex):
    s = -1.0 if convex else 1.0
    r = ee - centre
    rho = np.linalg.norm(r)
    u = r / rho
    t = s * np.array([-u[1], u[0]])
    u0 = np.array([np.cos(origin_angle), np.sin(origin_angle)])
    phi = s * np.arctan2(u0[0] * u[1] - u0[1] * u[0], u0 @ u)
    v = t @ ee_vel
    return t, -s * u, radius * phi, v, -u * v ** 2 / rho


def damped_inv(A, threshold, lam_max):
    """(A + lambda^2 I)^-1 of a 2x2 SPD matrix: lambda^2 = lam_max a_max (1 - (s / threshold)^2) when its
    eigenvalue ratio s = a_min / a_max is below ``threshold``, else 0 (docs/conventions.md)."""
    tr, det = A[0, 0] + A[1, 1], A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    hi = tr / 2 + np.sqrt(max(tr ** 2 / 4 - det, 0.0))
    s = max(det, 0.0) / hi ** 2
    lam2 = lam_max * hi * (1 - (s / threshold) ** 2) if 0 < threshold and s < threshold else 0.0
    return np.linalg.inv(A + lam2 * np.eye(2))


def law(kind, arm: PlanarArm, theta, theta_dot, f_meas, x_des, v_des, a_des, f_des, base_force, gains, surface,
        damping=(1.0e-3, 1.0e-3)):
    """Torque of RNS-C (``kind='rns'``) or OS-C (``'os'``); gravity off, as in the study.

    ``gains``: kp, kd, kf, k_null, k_rl, fb_mode (0 consistent, 1 delayed, 2 zero);
    ``surface``: centre (2,), radius, origin_angle, convex; ``damping``: (damping.threshold, damping.max).
    """
    T = arm.terms(theta, theta_dot)
    J = T["J"]
    t, n_out, x, v, tdv = task(T["ee"], J @ theta_dot, surface["centre"], surface["radius"],
                               surface["origin_angle"], surface["convex"])
    alpha = a_des + gains["kd"] * (v_des - v) + gains["kp"] * (x_des - x)
    f_ref = f_des + gains["kf"] * (f_des - f_meas)
    Vref = t * alpha + tdv
    n = arm.n
    if kind == "os":
        Minv = np.linalg.inv(T["M"])
        Me = damped_inv(J @ Minv @ J.T, *damping)
        Ce = Me @ (J @ Minv @ T["c"] - T["Jd_qd"])
        F = Me @ Vref + Ce - f_ref * n_out
        JM = Minv @ J.T @ Me
        return J.T @ F + (np.eye(n) - J.T @ JM.T) @ (-T["M"] @ (gains["k_null"] * theta_dot))
    M_A, M_Al, M_l = T["M_A"], T["M_Al"], T["M_l"]
    A_inv = damped_inv(M_Al @ M_Al.T, *damping)
    pinv = M_Al.T @ A_inv
    P = np.eye(n) - pinv @ M_Al
    thdd_rl = P @ T["dM_Al"].T @ A_inv @ M_Al @ theta_dot
    thdd_n = P @ (-gains["k_null"] * theta_dot) + gains["k_rl"] * thdd_rl
    f_A = f_ref * n_out
    tau0 = M_Al.T @ Vref + M_l @ (pinv @ (f_A - M_A @ Vref - T["C_A"]) + thdd_n) + T["c_l"]
    Gamma = M_l @ pinv + J.T                       # T = I, J_B = -J
    mode = int(gains["fb_mode"])
    if mode == 0:
        Minv = np.linalg.inv(T["M"])
        fm = f_meas * n_out
        K = (M_A @ J + M_Al) @ Minv                  # F_B = F0 + K tau (fixed-base accelerations)
        F0 = K @ (J.T @ fm - T["c"]) + M_A @ T["Jd_qd"] + T["C_A"] - fm
        F_B = np.linalg.solve(np.eye(2) - K @ Gamma, F0 + K @ tau0)
    elif mode == 1:
        F_B = np.asarray(base_force, float)
    else:
        F_B = np.zeros(2)
    return tau0 + Gamma @ F_B


def plant_ode(arm: PlanarArm, x, tau, env):
    """d/dt [theta; theta_dot] of the arm in contact with the surface (``env``: the surface.* parameters)."""
    n = arm.n
    th, thd = x[:n], x[n:]
    T = arm.terms(th, thd)
    J = T["J"]
    r = T["ee"] - np.array([env["surface.centre_x"], env["surface.centre_z"]])
    dist = np.linalg.norm(r)
    u = r / dist
    s = -1.0 if env["surface.convex"] > 0.5 else 1.0
    delta, delta_dot = s * (dist - env["surface.radius"]), s * (u @ (J @ thd))
    f = env["surface.stiffness"] * delta + env["surface.damping"] * delta_dot
    if env["surface.unilateral"] > 0.5:
        f = max(f, 0.0)
    force = -s * u * f
    return np.r_[thd, np.linalg.solve(T["M"], tau + J.T @ force - T["c"])]


def plant_step(arm: PlanarArm, x, tau, env, h, n_substeps):
    """``n_substeps`` classical RK4 steps of length h, tau held."""
    x = np.asarray(x, float)
    for _ in range(n_substeps):
        k1 = plant_ode(arm, x, tau, env)
        k2 = plant_ode(arm, x + h / 2 * k1, tau, env)
        k3 = plant_ode(arm, x + h / 2 * k2, tau, env)
        k4 = plant_ode(arm, x + h * k3, tau, env)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
