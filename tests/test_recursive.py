"""The recursive dynamics (plant/recursive.py) and the spatial laws built on them equal the expanded versions.

* ``RecursiveArm.functions()`` vs ``ArmModel.functions()`` (M, c, g, ee, J6, J6dot_qd, fd (ABA and CRBA +
  LDL^T), rnea, energy) on random states, the paper arm and the Panda;
* ``rns_terms`` vs ``SpatialRNSModel.terms`` (B at rest) on the Panda;
* the Panda laws (``SpatialController``, recursive) vs the first, expanded versions (``expanded=True``), every
  option, random states, measured wrench != reference in half of them;
* the plant step (plane contact, RK4) vs the same step on ArmModel's forward dynamics;
* the generated code is smaller (instruction counts).

Errors are norm-wise relative: max|new - old| / max|old|; the bound is 1e-9 everywhere.
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from helpers import rel

from rnsfmu.controller.linalg import sym_eig_jacobi
from rnsfmu.controller.spatial import SpatialController, _panda_arm, spatial_controller_vector
from rnsfmu.plant import ArmModel, SpatialRNSModel, panda, paper_arm
from rnsfmu.plant.recursive import RecursiveArm, dM_Al_T_times, rns_terms
from rnsfmu.plant.table import TablePlant

TOL = 1e-9
N_STATES = 30


@pytest.fixture(scope="module", params=["paper", "panda"])
def arms(request):
    desc = paper_arm(gravity=9.81) if request.param == "paper" else panda()
    return request.param, ArmModel(desc), RecursiveArm(desc)


def test_functions_equal_armmodel(arms, record):
    name, old_arm, new_arm = arms
    old, new = old_arm.functions(), new_arm.functions()
    p, n = old_arm.layout.values, old_arm.n
    rng = np.random.default_rng(0)
    worst = {}
    for i in range(N_STATES):
        q, qd, qdd = rng.uniform(-np.pi, np.pi, n), rng.uniform(-2, 2, n), rng.uniform(-5, 5, n)
        tau, w = rng.uniform(-20, 20, n), (rng.uniform(-10, 10, 6) if i % 2 else np.zeros(6))
        args = {"M": (q, p), "c": (q, qd, p), "g": (q, p), "ee": (q, p), "J6": (q, p), "J6dot_qd": (q, qd, p),
                "fd": (q, qd, tau, w, p), "rnea": (q, qd, qdd, w, p), "energy": (q, qd, p)}
        for key, a in args.items():
            o, m = old[key].call(list(a)), new[key].call(list(a))
            for j, (x, y) in enumerate(zip(o, m)):
                k = f"{key}:{old[key].name_out(j)}"
                worst[k] = max(worst.get(k, 0.0), rel(y.full(), x.full()))
        k = "fd_crba (CRBA + LDL^T)"
        worst[k] = max(worst.get(k, 0.0), rel(new["fd_crba"](q, qd, tau, w, p).full(), old["fd"](q, qd, tau, w, p).full()))
    record(f"recursive vs expanded ArmModel ({name}, {N_STATES} states)", worst)
    assert max(worst.values()) < TOL, worst
    if name == "panda":
        for key in ("M", "fd"):
            assert new[key].n_instructions() < 0.7 * ca.Function("x", old[key].sx_in(), old[key].call(old[key].sx_in()),
                                                                  {"cse": True}).n_instructions(), key


def test_rns_terms_equal_spatial_rns_model(record):
    desc = panda()
    arm, rec = ArmModel(desc), RecursiveArm(desc)
    rns = SpatialRNSModel(arm)
    n = arm.n
    th, thd, p = ca.SX.sym("th", n), ca.SX.sym("thd", n), ca.SX.sym("p", arm.np)
    t = rns_terms(rec, th, thd, p)
    t["dM_Al"] = ca.jtimes(t["M_Al"], th, thd)
    y = ca.SX.sym("y", 6)
    keys = ["M_A", "M_Al", "M_l", "CG_A", "cg_l", "T", "J_B", "J", "Jdot_qd", "T_inv", "R_ee", "p_ee", "M_N",
            "b_N", "dM_Al", "K"]
    f = ca.Function("f", [th, thd, p], [t[k] for k in keys])
    f_dy = ca.Function("f", [th, thd, p, y], [dM_Al_T_times(rec, t, thd, y)])
    P = arm.layout.values
    rng = np.random.default_rng(1)
    worst = dict.fromkeys(keys, 0.0)
    for _ in range(N_STATES):
        q, qd = desc.q0 + rng.normal(0, 0.5, n), rng.normal(0, 1.0, n)
        old = {k: v.full() for k, v in rns.terms(q, qd, P).items()}
        old["CG_A"], old["cg_l"] = old["C_A"] + old["G_A"], old["c_l"] + old["g_l"]
        old["K"] = old["M_A"] @ old["J"] + old["M_Al"]          # m0-sized cancellation in the old form
        new = dict(zip(keys, (x.full() for x in f(q, qd, P))))
        for k in keys:
            worst[k] = max(worst[k], rel(new[k], old[k]))
        yv = rng.normal(0, 1e-4, 6)
        worst["dM_Al^T y (analytic)"] = max(worst.get("dM_Al^T y (analytic)", 0.0),
                                            rel(f_dy(q, qd, P, yv).full(), old["dM_Al"].T @ yv[:, None]))
    record(f"rns_terms vs SpatialRNSModel.terms (Panda, {N_STATES} states)", worst)
    assert max(v for k, v in worst.items() if k != "K") < TOL, worst
    assert worst["K"] < 1e-7, worst      # the old K = M_A J + M_Al cancels m0-sized entries


GAINS = [{}, {"k_null": 1.0}, {"k_rl": 1.0}, {"dyn_consistent": 1.0}, {"tilde_without_base": 1.0, "k_null": 1.0, "k_rl": 1.0},
         {"fb_mode": 1.0, "k_null": 0.5, "k_rl": 1.0}, {"fb_mode": 2.0},
         {"fb_mode": 1.0, "dyn_consistent": 1.0, "k_null": 1.0, "k_rl": 1.0}]


@pytest.fixture(scope="module")
def laws():
    arm = _panda_arm()
    return arm, {(k, e): SpatialController(arm, k, expanded=e).function() for k in ("rns", "os") for e in (False, True)}


@pytest.mark.parametrize("kind", ["rns", "os"])
def test_laws_equal_expanded(laws, kind, record):
    arm, f = laws
    p = arm.layout.values
    rnea = arm.functions()["rnea"]
    rng = np.random.default_rng(11)
    worst = {}
    for i in range(N_STATES):
        th = arm.desc.q0 + rng.normal(0, 0.3, arm.n) if i % 3 else rng.uniform(-2.5, 2.5, arm.n)
        thd = rng.normal(0, 0.5, arm.n)
        w_meas = np.r_[rng.normal(0, 10, 3), rng.normal(0, 1, 3)]
        w_ref = w_meas + (rng.normal(0, 2, 6) if i % 2 else 0.0)
        V = np.r_[rng.normal(0, 0.5, 3), rng.normal(0, 1, 3)]
        base = rnea(th, np.zeros(arm.n), np.zeros(arm.n), w_meas, p).__getitem__(1).full().ravel()
        base = base + rng.normal(0, 5, 6)
        for g in (GAINS if kind == "rns" else [{}, {"k_null": 1.0}]):
            a = [th, thd, w_meas, V, w_ref, base, spatial_controller_vector(**g), p]
            old, new = f[(kind, True)](*a), f[(kind, False)](*a)
            for j, name in enumerate(["tau", "cond_mobility", "kinetic_energy", "F_B"]):
                x, y = old[j].full(), new[j].full()
                if np.abs(x).max() == 0:
                    assert np.abs(y).max() == 0
                    continue
                worst[name] = max(worst.get(name, 0.0), rel(y, x))
    record(f"{kind.upper()}-C recursive vs expanded ({N_STATES} states, {len(GAINS) if kind == 'rns' else 2} "
           f"option sets)", worst)
    assert max(worst.values()) < TOL, worst
    # the laws are MX graphs of SX pieces (their branches conditional calls): the size of the recursive law is that
    # of its one SX graph (RNS-C's expanded; OS-C's the SX formulation it equals, controller/spatial.py _os: its
    # expanded graph would count the Jacobi sweeps twice, in the damping branch and in cond_mobility's piece)
    def one_graph(e):
        g = f[(kind, e)]
        if kind == "os" and not e:
            ctrl = SpatialController(arm, "os")
            syms = ctrl.symbols()
            return ca.Function("os_sx", syms, list(ctrl.expressions(*syms)), {"cse": True})
        return g.expand() if g.is_a("MXFunction") else g
    size = {e: one_graph(e).n_instructions() for e in (False, True)}
    assert size[False] < 0.6 * size[True], size


def test_jacobi_round_robin():
    A = ca.SX.sym("A", 6, 6)
    f = ca.Function("eig", [A], [ca.vertcat(*sym_eig_jacobi(A, 6))])
    rng = np.random.default_rng(2)
    for _ in range(20):
        Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        lam = np.exp(rng.uniform(0, np.log(1e6), 6))
        B = Q @ np.diag(lam) @ Q.T
        assert rel(np.sort(f(0.5 * (B + B.T)).full().ravel()), np.sort(lam)) < 1e-9
    assert np.allclose(np.sort(f(np.eye(6)).full().ravel()), 1.0)         # a_pq = d = 0: no NaN


def test_plant_step_equals_expanded(record):
    """The table plant (plane contact at the TCP, friction on in half the cases) by the ABA equals the expanded
    matrices: ODE, one RK4 substep, outputs and a 1 ms step."""
    desc = panda()
    new, old = TablePlant(desc), TablePlant(desc, dynamics="expanded")
    Fn, Fo = new.functions(), old.functions()
    step_new, step_old = new.step_function(1e-4, 10), old.step_function(1e-4, 10)
    arm = ArmModel(desc)
    p = arm.layout.values
    ee = arm.functions()["ee"]
    rng = np.random.default_rng(4)
    worst = {"ode": 0.0, "outputs": 0.0, "1 ms step": 0.0}
    for i in range(10):
        q = desc.q0 + rng.normal(0, 0.3, desc.n)
        x = np.r_[q, rng.normal(0, 0.5, desc.n)]
        tau = rng.normal(0, 5, desc.n)
        e = new.values.copy()
        e[new.names.index("surface.point_z")] = ee(q, p)[0].full()[2, 0] + (0.002 if i % 2 else -0.002)
        e[new.names.index("surface.unilateral")] = float(i % 4 < 2)
        e[new.names.index("friction.on")] = float(i % 3 == 0)
        worst["ode"] = max(worst["ode"], rel(Fn["ode"](x, tau, e).full(), Fo["ode"](x, tau, e).full()))
        for a, b in zip(Fn["outputs"](x, tau, e), Fo["outputs"](x, tau, e)):
            worst["outputs"] = max(worst["outputs"], rel(a.full(), b.full()) if np.abs(b.full()).max() > 0 else 0.0)
        worst["1 ms step"] = max(worst["1 ms step"], rel(step_new(x, tau, e).full(), step_old(x, tau, e).full()))
    record("Panda plant (plane contact) recursive vs expanded", worst)
    assert max(worst.values()) < TOL, worst
