"""OS-C as an MX graph (controller/spatial.py ``os_graph``: the core one SX piece, the damping factor a conditional
call that computes the Jacobi eigenvalues only where ``linalg.far_from_singular`` cannot prove it 0, cond_mobility a
piece of its own) gives the outputs of the one SX graph it was (``_os`` / ``SpatialTaskController.sx_function``) to
the last bit, on both sides of the damping rule and with the task's options; and a Function of the torque alone no
longer computes the eigenvalues away from a singularity."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from rnsfmu.controller.spatial import SpatialController, spatial_controller_vector
from rnsfmu.controller.spatial_task import SpatialTaskController
from rnsfmu.plant import ArmModel, panda
from rnsfmu.plant.parameters import override


def _same(a, b, what):
    for name, x, y in zip(what, a, b):
        x, y = np.array(x), np.array(y)
        assert np.array_equal(x, y, equal_nan=True), (name, np.nanmax(np.abs(x - y)))


@pytest.fixture(scope="module")
def arm():
    return ArmModel(panda())


def test_the_bare_law_graph_equals_its_sx_graph(arm):
    ctrl = SpatialController(arm, "os")
    graph = ctrl.function()
    args = ctrl.symbols()
    sx = ca.Function("os_sx", args, list(ctrl.expressions(*args)), {"cse": True})
    assert graph.is_a("MXFunction") and sx.is_a("SXFunction")
    rng = np.random.default_rng(5)
    q0 = np.asarray(arm.desc.q0, float)
    damped = 0
    for k in range(16):
        c = spatial_controller_vector(k_null=1.0 * (k % 2), **{"damping.threshold": (1e-7, 1e-3, 0.5, 1.0)[k % 4]})
        a = [q0 + 0.4 * rng.standard_normal(7), rng.standard_normal(7), rng.standard_normal(6),
             rng.standard_normal(6), rng.standard_normal(6), rng.standard_normal(6), c, arm.layout.values]
        out = graph(*a)
        _same(out, sx(*a), graph.name_out())
        assert np.all(np.isfinite(np.array(out[0])))
        damped += float(out[4]) > 0
    assert 0 < damped < 16                                  # both sides of the damping rule were taken


def test_the_task_controller_graph_equals_its_sx_graph():
    ctrl = SpatialTaskController(panda(), "os")
    rng = np.random.default_rng(2)
    q0 = np.asarray(panda().q0, float)
    for integral in (False, True):
        graph, sx = ctrl.function(integral), ctrl.sx_function(integral)
        for trial in range(8):
            over = dict(k_null=1.0, kp_posture=20.0 * (trial % 2), gravity_joint_space=float(trial % 3 == 0),
                        fci_gravity=float(trial % 4 == 1), saturate=float(trial % 2), ki=5.0 * (trial % 2),
                        **{"damping.threshold": (1e-7, 1.0)[trial % 2], "tau_max[2]": 1.0})
            a = []
            for i, name in enumerate(graph.name_in()):
                v = 0.3 * rng.standard_normal(graph.size1_in(i))
                a.append({"c": override(ctrl.params, over, "task controller"), "p": ctrl.law.arm.layout.values,
                          "theta": q0 + 0.3 * rng.standard_normal(7)}.get(name, v))
            out = graph(*a)
            _same(out, sx(*a), graph.name_out())
            assert np.all(np.isfinite(np.array(out[0])))


def test_the_torque_alone_skips_the_eigenvalues_away_from_singularities(arm):
    """The instructions of the torque's Function: the Jacobi sweeps (OP_SQRT: one per rotation, 75 for 5 sweeps of
    a 6 x 6) sit in the damping branch and the cond piece; the torque's straight-line pieces have none."""
    f = SpatialController(arm, "os").function()
    mx = f.mx_in()
    tau = ca.Function("os_tau", mx, [f(*mx)[0]])
    called = set()

    def walk(g):
        for k in range(g.n_instructions()):
            node = g.instruction_MX(k)
            if node.is_call():
                h = node.which_function()
                if h.name() not in called:
                    called.add(h.name())
                    if h.is_a("MXFunction"):
                        walk(h)
    walk(tau)
    assert "os_damping" in called and "os_cond" not in called    # the conditional, not the cond piece
    all_called = set()
    called, all_called = all_called, called
    walk(f)
    assert "os_cond" in called
