"""Closed-loop properties of the spatial control laws (controller/spatial.py) on the Panda, gravity on.

As in test_controller.py, the contact wrench is an input: with the measured wrench equal to the reference
(w_meas = w_ref), the plant applies w_ref at the EE through the fixed-base forward dynamics
``ArmModel.functions()["fd"]`` (w_ee), and the resulting joint acceleration is compared with what the law
promises. OS-C is also checked against an independent numpy implementation on Pinocchio's dynamics.
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from helpers import rel

from rnsfmu.controller.linalg import cond_spd
from rnsfmu.controller.spatial import INPUTS, OUTPUTS, example_inputs, panda_law_functions, spatial_controller_vector
from rnsfmu.plant import ArmModel, SpatialRNSModel, panda
from rnsfmu.plant.description import panda_urdf_path

N_STATES = 20
TOL = 1e-9


class Setup:
    def __init__(self):
        self.arm = ArmModel(panda())
        self.laws = panda_law_functions()
        self.f = self.arm.functions()
        self.p = self.arm.layout.values.copy()
        self.n = self.arm.n
        self.q0 = np.asarray(self.arm.desc.q0, dtype=float)
        self.rns = SpatialRNSModel(self.arm)
        self.F = self.rns.functions()
        th, thd, y = ca.SX.sym("th", self.n), ca.SX.sym("thd", self.n), ca.SX.sym("y", self.n)
        M_Al = self.rns.terms(th, thd, ca.DM(self.p))["M_Al"]
        P = ca.DM.eye(self.n) - M_Al.T @ ca.solve(M_Al @ M_Al.T, M_Al)
        # (theta, theta_dot, y) -> d/dt[(I - M_Al^+ M_Al)] y, exactly (jtimes)
        self.pdot = ca.Function("Pdot", [th, thd, y], [ca.jtimes(P @ y, th, thd)])

    def terms(self, th, thd):
        J = self.F["terms"](th, thd, np.zeros(6), self.p)[self.rns.names.index("J")].full()
        out = self.F["terms"](theta=th, theta_dot=thd, V_A=J @ thd, p=self.p)
        return {k: v.full() for k, v in out.items()}

    def law(self, kind, th, thd, w_meas, V_dot_ref, w_ref, base_wrench=np.zeros(6), **gains):
        out = self.laws[kind](th, thd, w_meas, V_dot_ref, w_ref, base_wrench, spatial_controller_vector(**gains),
                              self.p)
        return [np.array(o).ravel() for o in out]

    def plant(self, th, thd, tau, w):
        """qdd and the task acceleration J6 qdd + J6dot qd of the fixed-base arm under tau and the EE wrench w."""
        qdd = self.f["fd"](th, thd, tau, w, self.p).full().ravel()
        acc = self.f["J6"](th, self.p).full() @ qdd + self.f["J6dot_qd"](th, thd, self.p).full().ravel()
        return qdd, acc


@pytest.fixture(scope="module")
def s():
    return Setup()


def random_case(s, rng):
    th = s.q0 + rng.normal(0, 0.15, s.n)
    thd = rng.normal(0, 0.5, s.n)
    V_dot_ref = np.r_[rng.normal(0, 0.5, 3), rng.normal(0, 1.0, 3)]
    w_ref = np.r_[rng.normal(0, 10.0, 3), rng.normal(0, 1.0, 3)]
    return th, thd, V_dot_ref, w_ref


def reactionless_residual(P, qdd):
    return float(np.abs(P @ qdd).max() / np.abs(qdd).max())


def test_interface(s):
    for kind, f in s.laws.items():
        assert f.name_in() == INPUTS and f.name_out() == OUTPUTS
        out = f(*example_inputs())
        assert all(np.isfinite(np.array(o)).all() for o in out)
        assert np.array(out[0]).shape == (s.n, 1) and np.array(out[3]).shape == (6, 1)


@pytest.mark.parametrize("kind, gains", [
    ("rns", {}), ("rns", {"k_null": 1.0}), ("rns", {"k_rl": 1.0}), ("rns", {"dyn_consistent": 1.0}),
    ("rns", {"tilde_without_base": 1.0, "k_null": 1.0, "k_rl": 1.0}), ("os", {}), ("os", {"k_null": 1.0}),
])
def test_task_acceleration_is_the_reference(s, kind, gains, record):
    """J6 qdd + J6dot qd = V_dot_ref (relative 1e-9) for both laws, null-space terms on or off; RNS-C without
    null-space terms is reactionless, (I - M_Al^+ M_Al) qdd = 0; with (23) (I - M_Al^+ M_Al) qdd =
    -k_null (I - M_Al^+ M_Al) qd; with (24) (I - Mbar_Al M_Al) qdd = 0 (checked as M_l qdd _|_ null(M_Al),
    which avoids forming Mbar_Al from m0-sized matrices in the test)."""
    rng = np.random.default_rng(7)
    worst = {"task acceleration": 0.0}
    for _ in range(N_STATES):
        th, thd, V_dot_ref, w_ref = random_case(s, rng)
        tau = s.law(kind, th, thd, w_ref, V_dot_ref, w_ref, **gains)[0]
        qdd, acc = s.plant(th, thd, tau, w_ref)
        worst["task acceleration"] = max(worst["task acceleration"], rel(acc, V_dot_ref))
        if kind == "rns" and "k_rl" not in gains:               # (21) adds a reactionless rate, see below
            t = s.terms(th, thd)
            M_Al = t["M_Al"]
            null = np.linalg.svd(M_Al)[2][-1]                # the 1-D null space of M_Al (n - 6 = 1)
            if "dyn_consistent" in gains:
                # reactionless for (24): theta_dd in range(M_l^-1 M_Al^T), i.e. M_l theta_dd _|_ null(M_Al)
                y = t["M_l"] @ qdd
                res = abs(null @ y) / np.abs(y).max()
            else:
                P = np.outer(null, null)                     # I - M_Al^+ M_Al
                res = np.abs(P @ qdd + gains.get("k_null", 0.0) * P @ thd).max() / np.abs(qdd).max()
            worst["null-space acceleration"] = max(worst.get("null-space acceleration", 0.0), float(res))
    record(f"{kind} {gains}", worst)
    assert max(worst.values()) < TOL, worst


def test_consistent_F_B_is_the_models_multiplier(s, record):
    """fb_mode 0: F_B is SpatialRNSModel.base_force under the computed torque, with the measured wrench (also
    when w_meas != w_ref), and the Newton-Euler base wrench minus B's weight; fed back as the measured base
    wrench (fb_mode 1), it reproduces the consistent torque; fb_mode 2 outputs F_B = 0."""
    rng = np.random.default_rng(5)
    m0, c0, g = s.arm.desc.base.mass, s.arm.desc.base.com, s.arm.desc.gravity
    weight = np.r_[m0 * g, np.cross(c0, m0 * g)]
    worst = {"F_B vs base_force": 0.0, "F_B vs NE base wrench - weight": 0.0, "tau delayed vs consistent": 0.0}
    for i in range(N_STATES):
        th, thd, V_dot_ref, w_ref = random_case(s, rng)
        w_meas = w_ref + (rng.normal(0, 2.0, 6) if i % 2 else 0.0)
        tau, _, _, F_B, _ = s.law("rns", th, thd, w_meas, V_dot_ref, w_ref, k_null=0.5, k_rl=1.0)
        R = s.f["ee"](th, s.p)[1].full()
        w_A = np.r_[R.T @ w_meas[:3], R.T @ w_meas[3:]]
        F_model = s.F["base_force"](th, thd, tau, w_A, s.p)[0].full().ravel()
        worst["F_B vs base_force"] = max(worst["F_B vs base_force"], rel(F_B, F_model))
        qdd, _ = s.plant(th, thd, tau, w_meas)
        base = s.f["rnea"](th, thd, qdd, w_meas, s.p)[1].full().ravel()
        worst["F_B vs NE base wrench - weight"] = max(worst["F_B vs NE base wrench - weight"],
                                                      rel(F_B, base - weight))
        tau_d, _, _, F_d, _ = s.law("rns", th, thd, w_meas, V_dot_ref, w_ref, base, k_null=0.5, k_rl=1.0, fb_mode=1)
        worst["tau delayed vs consistent"] = max(worst["tau delayed vs consistent"], rel(tau_d, tau))
        F_z = s.law("rns", th, thd, w_meas, V_dot_ref, w_ref, base, fb_mode=2)[3]
        assert not F_z.any()
    record("RNS-C consistent F_B (|F_B| ~ m0 g)", worst)
    assert max(worst.values()) < TOL, worst


def test_reactionless_acceleration_21_keeps_rl_velocity_zero(s, record):
    """Corollary 1: with theta_dot in the row space of M_Al, (21) makes d/dt[(I - M_Al^+ M_Al) theta_dot] = 0 in
    the designed closed loop (w = w_ref, consistent F_B), contact wrench and gravity present; without (21)
    the rate is not zero."""
    rng = np.random.default_rng(3)
    worst_with, worst_without = 0.0, 0.0
    for _ in range(N_STATES):
        th, thd, V_dot_ref, w_ref = random_case(s, rng)
        M_Al = s.terms(th, np.zeros(s.n))["M_Al"]
        Rproj = np.linalg.pinv(M_Al) @ M_Al
        thd = Rproj @ thd                                    # in the row space of M_Al
        P = np.eye(s.n) - Rproj
        for k_rl in (1.0, 0.0):
            tau = s.law("rns", th, thd, w_ref, V_dot_ref, w_ref, k_rl=k_rl)[0]
            qdd, _ = s.plant(th, thd, tau, w_ref)
            rate = P @ qdd + s.pdot(th, thd, thd).full().ravel()      # d/dt (P qd)
            scale = np.abs(qdd).max()
            if k_rl:
                worst_with = max(worst_with, float(np.abs(rate).max() / scale))
            else:
                worst_without = max(worst_without, float(np.abs(rate).max()))
    record("(21): rate of the reactionless velocity", {"with (21), rel.": worst_with,
                                                        "without (21), abs. [rad/s2]": worst_without})
    assert worst_with < TOL
    assert worst_without > 1e-3


def pin_panda():
    full = pin.buildModelFromUrdf(str(panda_urdf_path()))
    locked = [full.getJointId(name) for name in ("panda_finger_joint1", "panda_finger_joint2")]
    model = pin.buildReducedModel(full, locked, pin.neutral(full))
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    return model, model.getFrameId("panda_hand")


def test_os_against_numpy_on_pinocchio(s, record):
    """OS-C (5)-(6) in numpy on Pinocchio's M, nle, LOCAL_WORLD_ALIGNED Jacobian and classical EE acceleration."""
    model, fid = pin_panda()
    data = model.createData()
    frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    rng = np.random.default_rng(9)
    worst = 0.0
    for i in range(N_STATES):
        th, thd, V_dot_ref, w_ref = random_case(s, rng)
        k = 1.0 if i % 2 else 0.0
        M = pin.crba(model, data, th)
        M = np.triu(M) + np.triu(M, 1).T
        h = pin.nonLinearEffects(model, data, th, thd)
        pin.computeJointJacobians(model, data, th)
        pin.updateFramePlacements(model, data)
        J = pin.getFrameJacobian(model, data, fid, frame)
        pin.forwardKinematics(model, data, th, thd, np.zeros(s.n))
        a = pin.getFrameClassicalAcceleration(model, data, fid, frame)
        Jdqd = np.r_[a.linear, a.angular]
        Minv = np.linalg.inv(M)
        M_e = np.linalg.inv(J @ Minv @ J.T)
        F = M_e @ V_dot_ref + M_e @ (J @ Minv @ h - Jdqd) - w_ref
        J_M = Minv @ J.T @ M_e
        tau_np = J.T @ F + (np.eye(s.n) - J.T @ J_M.T) @ (-M @ (k * thd))
        tau = s.law("os", th, thd, w_ref, V_dot_ref, w_ref, k_null=k)[0]
        worst = max(worst, rel(tau, tau_np))
    record("OS-C vs numpy on Pinocchio", {"tau": worst})
    assert worst < TOL


def test_diagnostics(s, record):
    """cond_mobility (Jacobi eigenvalues) and kinetic_energy against numpy, for both laws."""
    rng = np.random.default_rng(13)
    worst = {"cond_mobility": 0.0, "kinetic_energy": 0.0, "cond of a random SPD 6x6 (cond up to 1e8)": 0.0}
    for _ in range(N_STATES):
        th, thd, V_dot_ref, w_ref = random_case(s, rng)
        M = s.f["M"](th, s.p).full()
        J = s.f["J6"](th, s.p).full()
        cond = np.linalg.cond(J @ np.linalg.solve(M, J.T))
        ke = 0.5 * thd @ M @ thd
        for kind in ("rns", "os"):
            _, c, e, _, _ = s.law(kind, th, thd, w_ref, V_dot_ref, w_ref)
            worst["cond_mobility"] = max(worst["cond_mobility"], rel(c, cond))
            worst["kinetic_energy"] = max(worst["kinetic_energy"], rel(e, ke))
    A = ca.SX.sym("A", 6, 6)
    f = ca.Function("cond", [A], [cond_spd(A)])
    for _ in range(N_STATES):
        Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        lam = np.exp(rng.uniform(0, np.log(1e8), 6))
        B = Q @ np.diag(lam) @ Q.T
        B = 0.5 * (B + B.T)
        key = "cond of a random SPD 6x6 (cond up to 1e8)"
        worst[key] = max(worst[key], rel(float(f(B)), np.linalg.cond(B)))
    record("diagnostics", worst)
    assert worst["cond_mobility"] < TOL and worst["kinetic_energy"] < TOL
    assert worst["cond of a random SPD 6x6 (cond up to 1e8)"] < 1e-6
