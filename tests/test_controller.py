"""Closed-loop properties of the control laws (controller/laws.py) on the plant's arm.

The contact force is an input here: with the measured force equal to the reference
(f_meas = f_des, hence f_ref = f_des), the plant's contact force f_des n_out is applied
through the fixed-base forward dynamics ``ArmModel.functions()["fd"]`` (w_ee), and the
resulting joint acceleration is compared with what the law promises.
"""
import casadi as ca
import numpy as np
import pytest

from rnsfmu.plant import PlanarRNSModel
from rnsfmu.families.planar.study import controller_function, simulate
from rnsfmu.scenarios import load_scenario, plant_system

N_STATES = 20


@pytest.fixture(scope="module")
def model():
    plant = plant_system()
    arm = plant.arm
    F = arm.functions()
    terms = PlanarRNSModel(arm).functions()["terms"]
    return plant, arm, F, terms


def _cp(s, name):
    return float(s.c[s.controller_names.index(name)])


def _task_reference(s, pe, pd, x_des, v_des, a_des):
    """V_dot_ref = t alpha + t_dot v from the task-frame formulas (design page Sec. 5), in numpy."""
    centre = np.array([_cp(s, "surface.centre_x"), _cp(s, "surface.centre_z")])
    sgn = 1 - 2 * _cp(s, "surface.convex")
    r_vec = pe - centre
    rho = np.linalg.norm(r_vec)
    u = r_vec / rho
    t = sgn * np.array([-u[1], u[0]])
    a0 = _cp(s, "surface.origin_angle")
    u0 = np.array([np.cos(a0), np.sin(a0)])
    phi = sgn * np.arctan2(u0[0] * u[1] - u0[1] * u[0], u0 @ u)
    x = _cp(s, "surface.radius") * phi
    v = t @ pd
    alpha = a_des + _cp(s, "kd") * (v_des - v) + _cp(s, "kp") * (x_des - x)
    return t * alpha - u * v ** 2 / rho, -sgn * u


def _closed_loop(model, s, rng, th=None, thd=None, f_meas_offset=0.0):
    """One random state near the path: (theta, theta_dot, qdd, J, Jdot qd, V_dot_ref, M_Al)."""
    plant, arm, F, terms = model
    p = np.asarray(s.p)
    if th is None:
        th = np.asarray(s.theta0) + rng.normal(0, 0.15, 3)
    if thd is None:
        thd = rng.normal(0, 0.5, 3)
    x_des, v_des, a_des, f_des = rng.normal(0, 0.05), rng.normal(0, 0.2), rng.normal(0, 0.5), rng.uniform(0, 20)
    ctrl = controller_function(s.controller)
    tau = np.array(ctrl(th, thd, f_des + f_meas_offset, x_des, v_des, a_des, f_des, np.zeros(2), s.c, p)[0]).ravel()
    pe = np.array(F["ee"](th, p)[0]).ravel()[[0, 2]]
    J = np.array(F["J6"](th, p))[[0, 2], :]
    V_dot_ref, n_out = _task_reference(s, pe, J @ thd, x_des, v_des, a_des)
    w = np.zeros(6)
    w[[0, 2]] = (f_des + f_meas_offset) * n_out           # the contact force the plant applies
    qdd = np.array(F["fd"](th, thd, tau, w, p)).ravel()
    Jdqd = np.array(F["J6dot_qd"](th, thd, p)).ravel()[[0, 2]]
    M_Al = np.array(terms(th, thd, J @ thd, p)[terms.name_out().index("M_Al")])
    return th, thd, qdd, J, Jdqd, V_dot_ref, M_Al


@pytest.mark.parametrize("scenario, overrides", [
    ("study1-rns", {}), ("study1-rns", {"k_null": 1.0}), ("study1-rns", {"k_rl": 1.0}),
    ("study1-rns", {"dyn_consistent": 1.0}),
    ("study1-os", {}), ("study1-os", {"k_null": 1.0}),
])
def test_task_acceleration_is_the_reference(model, scenario, overrides):
    """J qdd + Jdot qd = V_dot_ref to 1e-9 (RNS-C with the consistent F_B, OS-C); for RNS-C without null-space
    terms also (I - M_Al^+ M_Al) qdd = 0, with the damping (23) (I - M_Al^+ M_Al) qdd = -K (I - M_Al^+ M_Al) qd."""
    s = load_scenario(scenario, **overrides)
    rng = np.random.default_rng(7)
    for _ in range(N_STATES):
        th, thd, qdd, J, Jdqd, V_dot_ref, M_Al = _closed_loop(model, s, rng)
        np.testing.assert_allclose(J @ qdd + Jdqd, V_dot_ref, rtol=0, atol=1e-9)
        if s.controller == "rns" and not overrides:
            P = np.eye(3) - np.linalg.pinv(M_Al) @ M_Al
            np.testing.assert_allclose(P @ qdd, 0, atol=1e-9)
        if s.controller == "rns" and "k_null" in overrides:
            P = np.eye(3) - np.linalg.pinv(M_Al) @ M_Al
            np.testing.assert_allclose(P @ qdd, -P @ thd, atol=1e-9)


def _pdot_function(arm, p):
    """(theta, theta_dot, y) -> d/dt[(I - M_Al^+ M_Al)] y, exactly (casadi jtimes)."""
    th, thd, y = ca.SX.sym("th", 3), ca.SX.sym("thd", 3), ca.SX.sym("y", 3)
    M_Al = PlanarRNSModel(arm).terms(th, thd, ca.DM(p))["M_Al"]
    P = ca.DM.eye(3) - M_Al.T @ ca.solve(M_Al @ M_Al.T, M_Al)
    return ca.Function("Pdot", [th, thd, y], [ca.jtimes(P @ y, th, thd)])


def test_reactionless_acceleration_21_keeps_rl_velocity_zero(model):
    """Corollary 1, as a statement about the continuous closed loop.

    What (21) (second line) is: the null-space acceleration that makes d/dt[(I - M_Al^+ M_Al) qd] vanish
    whenever (I - M_Al^+ M_Al) qd = 0 -- a kinematic identity, P_dot qd = -P M_Al_dot^T (M_Al M_Al^T)^-1 M_Al qd
    for qd in the row space of M_Al. It needs no momentum conservation: the first line of (21), written with
    M_A V_A, equals the second only under (19), which contact forces break. So with the designed closed loop
    (the contact force equal to the one the law assumed, f = f_ref) the reactionless velocity stays exactly 0
    with contact forces present; without (21) it does not.
    """
    plant, arm, F, terms = model
    s1, s0 = load_scenario("study1-rns", k_rl=1.0), load_scenario("study1-rns")
    pdot = _pdot_function(arm, s1.p)
    rng = np.random.default_rng(3)
    worst_without = 0.0
    for _ in range(N_STATES):
        th = np.asarray(s1.theta0) + rng.normal(0, 0.15, 3)
        M_Al = np.array(terms(th, np.zeros(3), np.zeros(2), s1.p)[terms.name_out().index("M_Al")])
        R = np.linalg.pinv(M_Al) @ M_Al
        thd = R @ rng.normal(0, 0.5, 3)                          # in the row space of M_Al
        P = np.eye(3) - R
        for s in (s1, s0):
            seed = rng.integers(1 << 30)
            _, _, qdd, *_ = _closed_loop(model, s, np.random.default_rng(seed), th=th, thd=thd)
            rate = P @ qdd + np.array(pdot(th, thd, thd)).ravel()   # d/dt (P qd)
            if s is s1:
                np.testing.assert_allclose(rate, 0, atol=1e-9)
            else:
                worst_without = max(worst_without, np.abs(rate).max())
    assert worst_without > 1e-4


def _row_space_start(model, s):
    _, arm, F, terms = model
    th0 = np.asarray(s.theta0)
    M_Al = np.array(terms(th0, np.zeros(3), np.zeros(2), s.p)[terms.name_out().index("M_Al")])
    return np.linalg.pinv(M_Al) @ M_Al @ np.array([0.3, -0.2, 0.4])


def test_reactionless_acceleration_21_in_a_sampled_run(model):
    """Corollary 1 in the sampled loop (ZOH 1 ms), free motion (contact off, f_des = 0), qd(0) in the row space
    of M_Al: with (21) the reactionless velocity stays at the discretisation level (first order in the
    sampling period), without it drifts to a T-independent value ~12 times larger (measured 7.3e-5 vs 8.8e-4
    rad/s over 1 s).

    With the spring contact, the force loop does not track exactly (f != f_ref: the law assumes a rigid
    constraint), the realised acceleration differs from the designed one by M^-1 J^T (f - f_ref) n_out, whose
    reactionless part (21) cannot cancel: from the same start with contact the drift is ~3e-3 rad/s with or
    without (21) (measured), i.e. the claim holds only approximately with contact forces present.
    """
    base = load_scenario("study1-rns")
    # contact off: the smallest stiffness the plant accepts (1e-6 N/m: forces of ~1e-9 N here), no damping
    free = {"surface.stiffness": 1e-6, "surface.damping": 0.0, "f_peak": 0.0, "stop_time": 1.0,
            "theta_dot0": list(_row_space_start(model, base))}
    with_21 = simulate(load_scenario("study1-rns", k_rl=1.0, **free), progress=False)["nullspace_MAl"]
    without = simulate(load_scenario("study1-rns", k_rl=0.0, **free), progress=False)["nullspace_MAl"]
    assert with_21[0] < 1e-12 and without[0] < 1e-12
    assert with_21.max() < 0.2 * without.max()
    half = simulate(load_scenario("study1-rns", k_rl=1.0, sampling_period=5e-4, **free),
                    progress=False)["nullspace_MAl"]
    assert 1.6 < with_21.max() / half.max() < 2.5            # first order in T: a discretisation effect


def test_fb_mode_delayed_with_exact_base_force_equals_consistent(model):
    """fb_mode 1 uses the measured base force; fed with the consistent F_B (base force = F_B + m0 g, g = 0 here)
    it reproduces the consistent torque."""
    s = load_scenario("study1-rns")
    sd = load_scenario("study1-rns", fb_mode=1.0)
    ctrl = controller_function("rns")
    rng = np.random.default_rng(11)
    for _ in range(5):
        th = np.asarray(s.theta0) + rng.normal(0, 0.15, 3)
        thd = rng.normal(0, 0.5, 3)
        args = (th, thd, 4.0, 0.01, 0.05, 0.1, 5.0)
        out = ctrl(*args, np.zeros(2), s.c, s.p)
        tau_c, F_B = np.array(out[0]).ravel(), np.array(out[-1]).ravel()
        tau_d = np.array(ctrl(*args, F_B, sd.c, sd.p)[0]).ravel()
        np.testing.assert_allclose(tau_d, tau_c, rtol=1e-9, atol=1e-9)
