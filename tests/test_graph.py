"""plant/graph.py's split_invariant keeps every result to the last bit, and the spatial plant's RK4 built with it
(TablePlant._rk4: the ideal arm's dynamics when the options are off, the parameter terms once per step) equals
the plain RK4 of the plant's one ODE on every option, bit for bit."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from rnsfmu.plant.graph import split_invariant
from rnsfmu.plant.system import rk4_step


def _toy():
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 4)
    a = ca.sin(p[0]) * ca.exp(p[1]) / 3                 # parameter-only, used by x-terms
    b = ca.fmax(p[2], p[3]) ** 2                         # parameter-only, an output on its own
    y1 = a * x[0] + b * x[1] - ca.tanh(x[2] * p[3])
    y2 = ca.vertcat(b, p[0], 2.5, x[0] / a)              # an invariant output, an input, a constant
    return ca.Function("toy", [x, p], [y1, y2], ["x", "p"], ["y1", "y2"])


def test_split_invariant_gives_the_same_bits_and_moves_the_parameter_work():
    f = _toy()
    pre, main = split_invariant(f, ["p"])
    assert pre.name_in() == ["p"] and main.name_in() == ["x", "p", "d"] and main.name_out() == ["y1", "y2"]
    rng = np.random.default_rng(3)
    for _ in range(50):
        x, p = rng.standard_normal(3) * 3, rng.standard_normal(4) * 2
        d = pre(p)
        for got, want in zip(main(x, p, d), f(x, p)):
            assert np.array_equal(np.array(got), np.array(want))
    # sin, exp, the division, fmax and the square are pre's; main keeps what involves x
    names = {getattr(ca, k): k for k in dir(ca) if k.startswith("OP_")}
    ops = lambda g: {names[g.instruction_id(k)] for k in range(g.n_instructions())}   # noqa: E731
    assert {"OP_SIN", "OP_EXP", "OP_FMAX"} <= ops(pre)
    assert not {"OP_SIN", "OP_EXP", "OP_FMAX"} & ops(main)
    assert "OP_TANH" in ops(main) and "OP_TANH" not in ops(pre)


def test_split_invariant_keeps_sparsity_and_refuses_what_it_cannot_rewrite():
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p", 2)
    out = ca.SX(3, 3)
    out[0, 0], out[2, 1] = x[0] * ca.cos(p[0]), p[1] * p[0]
    f = ca.Function("sp", [x, p], [out], ["x", "p"], ["M"])
    pre, main = split_invariant(f, ["p"])
    assert main.sparsity_out(0) == f.sparsity_out(0)
    assert np.array_equal(np.array(main([1.5, 2], [0.3, -4], pre([0.3, -4]))), np.array(f([1.5, 2], [0.3, -4])))
    X = ca.MX.sym("x", 2)
    with pytest.raises(TypeError, match="not an SX Function"):
        split_invariant(ca.Function("m", [X], [2 * X]), ["i0"])


@pytest.fixture(scope="module")
def panda_plant():
    from rnsfmu.plant import panda
    from rnsfmu.plant.table import TablePlant
    return TablePlant(panda())


def test_the_plants_rk4_equals_the_plain_rk4_of_its_ode_on_every_option(panda_plant):
    from rnsfmu.plant.table import SWITCHES
    plant = panda_plant
    f = plant.functions()
    n = plant.n
    X, T, Q, H = ca.MX.sym("x", 2 * n), ca.MX.sym("tau", n), ca.MX.sym("q", plant.nq), ca.MX.sym("h")
    plain = ca.Function("plain", [X, T, Q, H], [rk4_step(f["ode"], X, T, Q, H)])
    rng = np.random.default_rng(7)
    q0 = np.asarray(plant.desc.q0, float)
    cases = [{}] + [{s: 1.0} for s in SWITCHES] + [{s: 1.0 for s in SWITCHES}, {"friction.on": 0.3}]
    for case in cases:
        env = plant.values.copy()
        for k, v in case.items():
            env[plant.names.index(k)] = v
        env[plant.names.index("payload.mass")] = 0.4
        for _ in range(4):
            x = np.r_[q0 + 0.3 * rng.standard_normal(n), rng.standard_normal(n)]
            tau = 5 * rng.standard_normal(n)
            want = np.array(plain(x, tau, env, 1e-4)).ravel()
            got = np.array(f["rk4"](x, tau, env, 1e-4)).ravel()
            assert np.array_equal(got, want), (case, np.abs(got - want).max())
