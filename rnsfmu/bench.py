"""``rnsfmu bench``: how fast the laws and the co-simulation run, against the alternatives, in one run.

Rows (each measured in the same process run, medians over repeats, with the spread
as (max - min) / median of the repeats; one evaluation timed in the CPU time of the timing thread, ``CLOCK``):

* one evaluation of RNS-C and OS-C and one plant step (1 ms = 10 RK4 substeps), by
  - ``C harness``: the CasADi-generated C (the FMUs' code generation options) called in a loop from a small C
    program (-O2, the FMUs' level),
  - ``FMU ctypes``: the FMU's fmi2SetReal/fmi2DoStep/fmi2GetReal called through ctypes
    with preallocated arrays (no fmpy layer: the runner's ``ssp.instance.RawCalls``),
  - ``fmpy FMU2Slave``: fmpy's setReal, doStep, getReal,
  - ``CasADi Python``: the casadi.Function called from Python,
  - ``numpy``: the independent numpy implementation (rnsfmu.numpy_laws), checked to give the
    same torque before it is timed;
  the ratio column is time / C harness;
* a whole study (study1-rns, 6 s at 1 ms): the fmpy runner (Gauss-Seidel and Jacobi), fmpy's
  own simulate_ssp, libcosim (pinned to one core; also with no observer, its own cost alone)
  and the reference simulation, each in a child process (wall time, macro steps per second,
  real-time factor, peak RSS);
* the Panda (7 joints, 6-D pose task): RNS-C and OS-C of controller/spatial.py and a plant step
  (1 ms = 10 RK4 substeps of the forward dynamics, spring-damper point contact on a plane at the EE,
  plant/recursive.py): generated C of the recursive version (the targets beside it) and of the first,
  expanded-matrix version (``C expanded (old)``; the ratio column is old / new), and CasADi from Python
  (there is no Panda FMU, so no FMU rows).
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
from fmpy.ssp.simulation import simulate_ssp

from . import sweep
from .controller import Controller
from .controller.spatial import SpatialController, example_inputs, panda_law_functions
from .engines import build_fmus, pack, to_table
from .families.planar.study import simulate
from .fmu import builder
from .fmu.codegen import codegen_options
from .fmu.models import build_all
from .fmu.spatial_models import build_arm
from .numpy_laws import PlanarArm, law, plant_step
from .plant import ArmModel, panda
from .plant.arms import arm_description
from .plant.description import panda_urdf_path
from .plant.table import TablePlant
from .progress import BuildProgress
from .scenarios import load_scenario, plant_system
from .ssp.cosim import LIBCOSIM_MISSING, have_libcosim, simulate_libcosim
from .ssp.instance import FmuInstance, address
from .ssp.runner import RawResult, simulate as run_archive

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "%(header)s"
int main(void) {
    static const double in_data[] = {%(inputs)s};
    const double* arg[%(sz_arg)d];
    double* res[%(sz_res)d];
    long long int iw[%(sz_iw)d];
    double w[%(sz_w)d];
    double out[%(n_out)d];
    volatile double sink = 0.0;
    int r, i;
%(arg_setup)s
%(res_setup)s
    for (r = 0; r < %(repeats)d; ++r) {
        struct timespec a, b;
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &a);
        for (i = 0; i < %(calls)d; ++i) {
            if (%(fname)s(arg, res, iw, w, 0)) return 1;
            sink += out[0];
        }
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &b);
        printf("%%.6f\n", ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / %(calls)d / 1e3);
    }
    printf("out");
    for (i = 0; i < %(n_out)d; ++i) printf(" %%.17g", out[i]);
    printf("\n");
    return sink == 12345.678 ? 2 : 0;
}
"""


def _stats(samples):
    s = np.asarray(samples, float)
    med = float(np.median(s))
    return med, float((s.max() - s.min()) / med) if med > 0 else 0.0


BUDGET = {"full": 0.25, "quick": 0.02}   # seconds per repeat of a Python-timed row


# The one-evaluation rows time the CPU time of the timing thread (time.thread_time, CLOCK_THREAD_CPUTIME_ID in the
# C programs), not the wall clock: on a shared machine a wall clock also counts the time the thread waited for a
# core, by which a load of 7 on 2 cores moved rows measured minutes apart by up to 10x (docs/speed.md of 2026-12-22:
# Pinocchio's ABA 27.3 us against 2.6 us idle), so their ratios said nothing. CPU time still feels a loaded
# machine's shared caches, a few percent.
CLOCK = "CPU time of the timing thread"


def _timeit(fn, calls, repeats, budget=None):
    """Microseconds per call (CPU time of this thread), one number per repeat; ``calls`` is cut so that a repeat
    lasts about ``budget`` s."""
    budget = BUDGET["quick" if repeats < 5 else "full"] if budget is None else budget
    t0 = time.thread_time()
    fn()
    one = time.thread_time() - t0
    calls = max(3, min(calls, int(budget / max(one, 1e-9))))
    out = []
    for _ in range(repeats):
        t0 = time.thread_time()
        for _ in range(calls):
            fn()
        out.append((time.thread_time() - t0) / calls * 1e6)
    return out


def c_harness(function: ca.Function, inputs: list, calls: int, repeats: int, workdir: Path, opt: str = "-O2"):
    """Microseconds per call (CPU time) of ``function``'s generated C compiled at ``opt`` (list per repeat) and its
    first output. The C is generated with the FMUs' own options (``codegen.codegen_options``: the same code an FMU
    of ``function`` runs)."""
    workdir.mkdir(parents=True, exist_ok=True)
    name = function.name()
    cg = ca.CodeGenerator(f"{name}_gen.c", codegen_options(name))
    cg.add(function)
    cg.generate(str(workdir) + "/")
    flat, arg_setup, offset = [], [], 0
    for i, v in enumerate(inputs):
        v = np.atleast_1d(np.asarray(v, float)).ravel(order="F")
        assert v.size == function.nnz_in(i), (function.name_in(i), v.size)
        flat += [repr(float(x)) for x in v]
        arg_setup.append(f"    arg[{i}] = in_data + {offset};")
        offset += v.size
    n_out = function.nnz_out(0)
    res_setup = ["    res[0] = out;"] + [f"    res[{i}] = 0;" for i in range(1, function.n_out())]
    src = HARNESS % dict(header=f"{name}_gen.h", inputs=", ".join(flat) or "0", sz_arg=max(function.sz_arg(), 1),
                         sz_res=max(function.sz_res(), 1), sz_iw=max(function.sz_iw(), 1),
                         sz_w=max(function.sz_w(), 1), n_out=n_out, arg_setup="\n".join(arg_setup),
                         res_setup="\n".join(res_setup), repeats=repeats, calls=calls, fname=name)
    (workdir / f"{name}_harness.c").write_text(src)
    exe = workdir / f"{name}_harness"
    subprocess.run([os.environ.get("CC", "cc"), opt, "-std=c99", "-o", str(exe), str(workdir / f"{name}_harness.c"),
                    str(workdir / f"{name}_gen.c"), "-lm"], check=True, capture_output=True)
    lines = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split("\n")
    times = [float(x) for x in lines if x and not x.startswith("out")]
    out = np.array([float(x) for x in next(x for x in lines if x.startswith("out")).split()[1:]])
    return times, out


def _open_fmu(fmu_path: Path, params: dict | None = None):
    """The FMU through the runner's own instance wrapper (``ssp.instance.FmuInstance``): extracted into a folder of
    its own, instantiated, ``params`` set by type, initialised. Its ``raw()`` calls are the runner's stepping
    route, its ``fmu`` fmpy's FMU2Slave."""
    fmu = FmuInstance.open(fmu_path, "bench")
    try:
        fmu.start(params or {})
    except BaseException:
        fmu.close()
        raise
    return fmu


def _fmu_rows(fmu_path, params, in_names, in_values, out_names, expected, calls, repeats):
    """Two rows for one FMU: set the inputs, doStep(1 ms), get the outputs, by the runner's raw ctypes calls
    (``FmuInstance.raw``, preallocated arrays) and by fmpy's FMU2Slave."""
    rows = {}
    fmu = _open_fmu(fmu_path, params)
    raw = fmu.raw()
    vr_in, vr_out = fmu.value_refs(in_names), fmu.value_refs(out_names)
    val_in, val_out, values_in = np.zeros(len(in_names)), np.zeros(len(out_names)), np.asarray(in_values, float)
    a_vr_in, a_in, a_vr_out, a_out = address(vr_in), address(val_in), address(vr_out), address(val_out)
    set_real, get_real, do_step, c = raw.set_real, raw.get_real, raw.do_step, raw.c
    n_in, n_out, state = len(in_names), len(out_names), {"t": 0.0}

    def ctypes_call():
        val_in[:] = values_in
        set_real(c, a_vr_in, n_in, a_in)
        do_step(c, state["t"], 1e-3, 1)
        state["t"] += 1e-3
        get_real(c, a_vr_out, n_out, a_out)
        return val_out.copy()

    assert np.allclose(ctypes_call(), expected, rtol=1e-12, atol=1e-12), "FMU via ctypes disagrees"
    rows["FMU ctypes"] = _timeit(ctypes_call, calls, repeats)
    fmu.close()
    fmu = _open_fmu(fmu_path, params)
    slave, vin, vout, values = fmu.fmu, [fmu.vr[n] for n in in_names], [fmu.vr[n] for n in out_names], list(
        map(float, in_values))
    state["t"] = 0.0

    def fmpy_call():
        slave.setReal(vin, values)
        slave.doStep(state["t"], 1e-3)
        state["t"] += 1e-3
        return slave.getReal(vout)

    assert np.allclose(fmpy_call(), expected, rtol=1e-12, atol=1e-12), "FMU via fmpy disagrees"
    rows["fmpy FMU2Slave"] = _timeit(fmpy_call, calls, repeats)
    fmu.close()
    return rows


def _law_rows(kind, fmus, calls, repeats, workdir):
    sc = load_scenario(f"study1-{kind}")
    plant = plant_system()
    ctrl = Controller(plant.arm, kind)
    f = ctrl.function()
    th = sc.theta0 + np.array([0.05, -0.1, 0.08])
    u = [th, np.array([0.2, -0.3, 0.25]), 6.0, 0.01, 0.05, 0.2, 8.0, np.array([3.0, -4.0])]
    args = u + [sc.c, sc.p]
    tau_ref = np.array(f(*args)[0]).ravel()
    rows = {}
    t_c, out_c = c_harness(f, args, calls, repeats, workdir / f"c_{kind}")
    assert np.allclose(out_c, tau_ref, rtol=1e-12, atol=1e-12), (out_c, tau_ref)
    rows["C harness"] = t_c
    # the controller FMU: 13 inputs set, tau read (the law runs when the output is read)
    in_names = [f"theta[{k}]" for k in (1, 2, 3)] + [f"theta_dot[{k}]" for k in (1, 2, 3)] + [
        "f_meas", "x_des", "v_des", "a_des", "f_des", "base_force_x", "base_force_z"]
    fmu_params = dict(zip(sc.controller_names, sc.c)) | dict(zip(plant.arm.layout.names, sc.p))
    n_py = max(calls // 20, 200)
    rows |= _fmu_rows(fmus[f"rnsfmu_{kind}_controller"], fmu_params, in_names,
                      np.r_[u[0], u[1], u[2:7], u[7]], ["tau[1]", "tau[2]", "tau[3]"], tau_ref, n_py, repeats)
    rows["CasADi Python"] = _timeit(lambda: f(*args), n_py, repeats)
    gains = {k: sc.c[ctrl.index[k]] if k in ctrl.index else 0.0 for k in ("kp", "kd", "kf", "k_null", "k_rl",
                                                                           "fb_mode")}
    surface = dict(centre=sc.c[[ctrl.index["surface.centre_x"], ctrl.index["surface.centre_z"]]],
                   radius=sc.c[ctrl.index["surface.radius"]], origin_angle=sc.c[ctrl.index["surface.origin_angle"]],
                   convex=bool(sc.c[ctrl.index["surface.convex"]]))
    np_arm = PlanarArm([1, 1, 1], [0.5] * 3, [10] * 3, [0.83] * 3, sc.p[plant.arm.layout.index["base.mass"]])
    tau_np = law(kind, np_arm, *u, gains, surface)
    assert np.allclose(tau_np, tau_ref, rtol=1e-9, atol=1e-9 * np.abs(tau_ref).max()), (tau_np, tau_ref)
    rows["numpy"] = _timeit(lambda: law(kind, np_arm, *u, gains, surface), n_py, repeats)
    return rows


def _plant_rows(fmus, calls, repeats, workdir):
    sc = load_scenario("study1-rns")
    plant = plant_system()
    f = plant.functions()
    x, tau, q = sc.x0 + np.r_[0.02, -0.03, 0.01, 0.1, -0.2, 0.3], np.array([3.0, -2.0, 1.0]), sc.q
    xs, ts, qs = ca.SX.sym("x", 6), ca.SX.sym("tau", 3), ca.SX.sym("q", plant.nq)
    xn = xs
    for _ in range(10):
        xn = f["rk4"](xn, ts, qs, 1e-4)
    step = ca.Function("plant_1ms", [xs, ts, qs], [xn])
    x_ref = np.array(step(x, tau, q)).ravel()
    rows = {}
    t_c, out_c = c_harness(step, [x, tau, q], max(calls // 10, 100), repeats, workdir / "c_plant")
    assert np.allclose(out_c, x_ref, rtol=1e-12, atol=1e-12)
    rows["C harness"] = t_c
    params = dict(zip(plant.names, q)) | {f"theta0[{k}]": x[k - 1] for k in (1, 2, 3)} | {
        f"theta_dot0[{k}]": x[k + 2] for k in (1, 2, 3)}
    out_names = [f"theta[{k}]" for k in (1, 2, 3)] + [f"theta_dot[{k}]" for k in (1, 2, 3)]
    n_py = max(calls // 50, 100)
    # each call steps on from the last state: only the first call's result is compared
    rows |= _fmu_rows(fmus["rnsfmu_plant"], params, ["tau[1]", "tau[2]", "tau[3]"], tau,
                      out_names, x_ref, n_py, repeats)
    rows["CasADi Python"] = _timeit(lambda: step(x, tau, q), n_py, repeats)
    np_arm = PlanarArm([1, 1, 1], [0.5] * 3, [10] * 3, [0.83] * 3, 1.0)
    env = dict(zip(plant.names[plant.arm.np:], q[plant.arm.np:]))
    x_np = plant_step(np_arm, x, tau, env, 1e-4, 10)
    assert np.allclose(x_np, x_ref, rtol=1e-9, atol=1e-9), (x_np, x_ref)
    rows["numpy"] = _timeit(lambda: plant_step(np_arm, x, tau, env, 1e-4, 10), max(n_py // 5, 20), repeats)
    return rows


# issue 21 item 2: the C harness (-O2) time as a multiple of Pinocchio's C++ ABA of the same arm in the same run
PANDA_ABA_TARGETS = {"Panda RNS-C law": 1.2, "Panda OS-C law": 0.8, "Panda plant step 1 ms": 4.0}
OPT_LEVELS = ("-O1", "-O3")       # the Panda's C harness rows also compiled at these (full mode only)


@functools.lru_cache(maxsize=None)
def _panda_arm():
    """The Panda as the Panda laws of ``controller.spatial.panda_law_functions`` build it (``plant.panda()``'s
    description: panda_hand, its ready pose), through the public names of ``plant``."""
    return ArmModel(panda())


def _panda_state():
    """The Panda's plant state of the bench: in contact (2 mm into a horizontal plane under the EE), moving, the
    torque holding it against gravity: (arm, q, x = [q, qd], tau, contact point)."""
    arm = _panda_arm()
    p = arm.layout.values
    q = np.asarray(arm.desc.q0, float) + 0.05
    x = np.r_[q, 0.1 * np.array([1.0, -0.5, 0.3, 0.8, -0.2, 0.4, -0.6])]
    tau = arm.functions()["g"](q, p).full().ravel()
    point = arm.functions()["ee"](q, p)[0].full().ravel() + np.array([0.0, 0.0, 0.002])
    return arm, q, x, tau, point


def _panda_rows(calls, repeats, workdir):
    """The 7-joint Panda (6-D pose task; controller/spatial.py, plant/recursive.py): the laws and a plant step
    (1 ms = 10 RK4 substeps of the forward dynamics with a spring-damper point contact on a plane at the EE),
    generated C of the recursive version and of the first, expanded-matrix version, and CasADi from Python."""
    laws, args = panda_law_functions(), example_inputs()
    arm, q, x, tau, point = _panda_state()
    levels = () if repeats < 5 else OPT_LEVELS          # quick mode: -O2 only

    def harness(fn, inputs, n, ref, name):
        """{route: samples} of fn's C at -O2 and at each of ``levels``, every one checked against ``ref``."""
        out = {}
        for opt in ("-O2", *levels):
            t, got = c_harness(fn, inputs, n, repeats, workdir / f"{name}{opt}", opt=opt)
            assert np.allclose(got, ref, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(ref).max())), (name, opt, got, ref)
            out["C harness" if opt == "-O2" else f"C harness {opt}"] = t
        return out
    rows = {}
    for kind, fn in laws.items():
        ref = np.array(fn(*args)[0]).ravel()
        row = harness(fn, args, max(calls // 10, 100), ref, fn.name())
        old = SpatialController(arm, kind, expanded=True).function()
        t_old, out_old = c_harness(old, args, max(calls // 20, 50), repeats, workdir / old.name())
        assert np.allclose(out_old, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max()), (kind, out_old, ref)
        # the torque alone (what an FMU read of tau costs: the controller's output_fast): OS-C's eigenvalues only
        # near a singularity there (controller/spatial.py os_graph)
        mx = fn.mx_in()
        tau_fn = ca.Function(f"{fn.name()}_tau", mx, [fn(*mx)[0]])
        t_tau, out_tau = c_harness(tau_fn, args, max(calls // 10, 100), repeats, workdir / tau_fn.name())
        assert np.array_equal(out_tau, ref), (kind, out_tau, ref)
        rows[f"Panda {kind.upper()}-C law"] = row | {
            "C torque alone": t_tau, "C expanded (old)": t_old,
            "CasADi Python": _timeit(lambda fn=fn: fn(*args), max(calls // 50, 50), repeats)}
    # plant: in contact (2 mm into a horizontal plane under the EE), moving, some torque
    new, old = TablePlant(arm.desc, point=point), TablePlant(arm.desc, dynamics="expanded", point=point)
    env = new.values
    step, step_old = new.step_function(1e-4, 10), old.step_function(1e-4, 10)
    ref = np.array(step(x, tau, env)).ravel()
    row = harness(step, [x, tau, env], max(calls // 50, 50), ref, "panda_plant")
    t_old, out_old = c_harness(step_old, [x, tau, env], max(calls // 100, 20), repeats, workdir / "panda_plant_old")
    assert np.allclose(out_old, ref, rtol=1e-9, atol=1e-9)
    rows["Panda plant step 1 ms"] = row | {"C expanded (old)": t_old,
                                           "CasADi Python": _timeit(lambda: step(x, tau, env),
                                                                    max(calls // 200, 20), repeats)}
    # what the 1 ms step is made of: 10 substeps x 4 RK4 stages, each one evaluation of the dynamics (here the full
    # ODE, every option in: the FMU's Model Exchange derivative; its RK4 runs the ideal arm's, cheaper)
    ode = new.functions()["ode"]
    rows["Panda plant dynamics"] = harness(ode, [x, tau, env], max(calls // 10, 100),
                                           np.array(ode(x, tau, env)).ravel(), "panda_plant_ode")
    return rows


def _pinocchio_rows(calls, repeats, workdir):
    """The yardstick of the Panda rows: Pinocchio's C++ ABA and CRBA at the Panda plant row's state."""
    _, q, x, tau, _ = _panda_state()
    return pinocchio_rows(q, x[7:], tau, calls, repeats, workdir / "pinocchio")


PIN_CPP = r"""
// Pinocchio's C++ ABA and CRBA on a model built from the numbers of the Python model (rnsfmu bench)
#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <time.h>
using namespace pinocchio;
static const int N = %(n)d;
static const int parent[N] = {%(parents)s};
static const int kind[N] = {%(kinds)s};          // 0, 1, 2: revolute about x, y, z; 3: unaligned (axis)
static const double axis[N][3] = {%(axes)s};
static const double rot[N][9] = {%(rots)s};      // joint placement: rotation (row-major), translation
static const double pos[N][3] = {%(poss)s};
static const double mass[N] = {%(masses)s};
static const double lever[N][3] = {%(levers)s};
static const double inertia[N][9] = {%(inertias)s};
static const double qv[3][N] = {%(qv)s};
static double us(const timespec& a, const timespec& b, int calls) {
    return ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / calls / 1e3;
}
int main(int argc, char** argv) {
    const int calls = argc > 1 ? std::atoi(argv[1]) : 1000, repeats = argc > 2 ? std::atoi(argv[2]) : 3;
    Model m;
    m.gravity.linear(Eigen::Vector3d(%(gravity)s));
    for (int i = 0; i < N; ++i) {
        SE3 place(Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(rot[i]),
                  Eigen::Map<const Eigen::Vector3d>(pos[i]));
        JointIndex j;
        if (kind[i] == 0) j = m.addJoint(parent[i], JointModelRX(), place, "j" + std::to_string(i));
        else if (kind[i] == 1) j = m.addJoint(parent[i], JointModelRY(), place, "j" + std::to_string(i));
        else if (kind[i] == 2) j = m.addJoint(parent[i], JointModelRZ(), place, "j" + std::to_string(i));
        else j = m.addJoint(parent[i], JointModelRevoluteUnaligned(Eigen::Map<const Eigen::Vector3d>(axis[i])),
                            place, "j" + std::to_string(i));
        m.appendBodyToJoint(j, Inertia(mass[i], Eigen::Map<const Eigen::Vector3d>(lever[i]),
                                       Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(inertia[i])),
                            SE3::Identity());
    }
    Data d(m);
    Eigen::VectorXd q = Eigen::Map<const Eigen::VectorXd>(qv[0], N), v = Eigen::Map<const Eigen::VectorXd>(qv[1], N),
                    tau = Eigen::Map<const Eigen::VectorXd>(qv[2], N);
    volatile double sink = 0.0;
    for (int r = 0; r < repeats; ++r) {
        timespec a, b, c;
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &a);
        for (int i = 0; i < calls; ++i) { aba(m, d, q, v, tau); sink += d.ddq[0]; }
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &b);
        for (int i = 0; i < calls; ++i) { crba(m, d, q); sink += d.M(0, 0); }
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c);
        std::printf("%%.6f %%.6f\n", us(a, b, calls), us(b, c, calls));
    }
    aba(m, d, q, v, tau);
    std::printf("ddq");
    for (int i = 0; i < N; ++i) std::printf(" %%.17g", d.ddq[i]);
    crba(m, d, q);
    std::printf("\nM");
    for (int i = 0; i < N; ++i) for (int k = i; k < N; ++k) std::printf(" %%.17g", d.M(i, k));
    std::printf("\n");
    return sink == 12345.678 ? 2 : 0;
}
"""
PIN_FLAGS = ["-std=c++17", "-O3", "-DNDEBUG", "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
             "-DBOOST_MPL_LIMIT_LIST_SIZE=30", "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30"]   # as Pinocchio's own build


def _pinocchio_includes():
    """The include folders of the `pin` wheel's C++ headers (Pinocchio, Boost) and of Eigen (the wheel's prefix, else
    CasADi's copy); raises RuntimeError naming what is missing."""
    try:
        import pinocchio
    except ImportError as exc:
        raise RuntimeError(f"no pinocchio module ({exc}): pip install pin") from None
    here = Path(pinocchio.__file__).resolve()
    prefix = next((p for p in here.parents if p.name == "cmeel.prefix"), None)
    if prefix is None or not (prefix / "include" / "pinocchio" / "multibody.hpp").is_file():
        raise RuntimeError(f"no Pinocchio C++ headers next to {here} (the `pin` wheel ships them in cmeel.prefix)")
    eigen = next((d for d in (prefix / "include" / "eigen3", Path(ca.__file__).parent / "include" / "eigen3")
                  if (d / "Eigen" / "Core").is_file()), None)
    if eigen is None:
        raise RuntimeError("no Eigen headers (neither in the pin wheel's prefix nor in CasADi's include folder)")
    return [prefix / "include", eigen]


def pinocchio_model(arm: str = "panda"):
    """Pinocchio's model of ``arm`` from its URDF (the Panda: fingers locked, as the tests build it)."""
    import pinocchio as pin
    if arm != "panda":
        raise ValueError(f"the Pinocchio yardstick is built for the Panda only, not {arm!r}")
    full = pin.buildModelFromUrdf(str(panda_urdf_path()))
    locked = [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    model = pin.buildReducedModel(full, locked, pin.neutral(full))
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    return model


def pinocchio_rows(q, v, tau, calls, repeats, workdir: Path, cache: Path | None = None) -> dict:
    """Pinocchio's C++ ABA and CRBA of the Panda at (q, v, tau), compiled from the `pin` wheel's headers (a minute
    or two of CPU; the program is kept in ``cache``, default BUILD/bench, under the hash of its source, flags and
    compiler, so a later bench reuses it): {"ABA": [us per call, per repeat], "CRBA": [...]}, checked against
    Pinocchio's Python ABA and CRBA of the same model (1e-12); {"unavailable": reason} when the headers or a C++
    compiler are missing or the build fails."""
    import pinocchio as pin
    try:
        includes = _pinocchio_includes()
    except RuntimeError as exc:
        return {"unavailable": str(exc)}
    cxx = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
    if not cxx:
        return {"unavailable": "no C++ compiler (c++, g++ or $CXX)"}
    model = pinocchio_model()
    n = model.nv
    kinds, axes = [], []
    for i in range(1, model.njoints):
        short = model.joints[i].shortname()
        k = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2, "JointModelRevoluteUnaligned": 3}.get(short)
        if k is None:
            return {"unavailable": f"joint type {short} is not in the C++ yardstick"}
        kinds.append(k)
        axes.append(np.asarray(model.joints[i].axis, float) if k == 3 else np.zeros(3))

    def arr(rows):
        return ", ".join("{" + ", ".join(repr(float(x)) for x in np.ravel(r)) + "}" for r in rows)
    pl = [model.jointPlacements[i] for i in range(1, model.njoints)]
    inr = [model.inertias[i] for i in range(1, model.njoints)]
    src = PIN_CPP % dict(
        n=n, parents=", ".join(str(int(model.parents[i])) for i in range(1, model.njoints)),
        kinds=", ".join(map(str, kinds)), axes=arr(axes), rots=arr([x.rotation for x in pl]),
        poss=arr([x.translation for x in pl]), masses=", ".join(repr(float(x.mass)) for x in inr),
        levers=arr([x.lever for x in inr]), inertias=arr([x.inertia for x in inr]), qv=arr([q, v, tau]),
        gravity=", ".join(repr(float(x)) for x in model.gravity.linear))
    if cache is None:
        from .engines import build_dir
        cache = build_dir() / "bench"
    version = subprocess.run([cxx, "--version"], capture_output=True, text=True).stdout
    key = hashlib.sha256("\0".join([src, *PIN_FLAGS, *map(str, includes), version]).encode()).hexdigest()[:16]
    exe = Path(cache) / f"pin_bench-{key}"
    if not exe.is_file():
        workdir.mkdir(parents=True, exist_ok=True)
        (workdir / "pin_bench.cpp").write_text(src)
        tmp = workdir / "pin_bench"
        cmd = [cxx, *PIN_FLAGS, *(f"-I{d}" for d in includes), str(workdir / "pin_bench.cpp"), "-o", str(tmp)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            last = (r.stderr.strip().splitlines() or ["failed"])[-1]
            return {"unavailable": f"compiling Pinocchio's C++ failed: {last[:300]}"}
        exe.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(tmp, exe.with_suffix(".tmp"))
        os.replace(exe.with_suffix(".tmp"), exe)
    lines = subprocess.run([str(exe), str(calls), str(repeats)], check=True, capture_output=True,
                           text=True).stdout.splitlines()
    times = [tuple(map(float, ln.split())) for ln in lines if ln and ln[0].isdigit()]
    ddq = np.array([float(x) for x in next(ln for ln in lines if ln.startswith("ddq")).split()[1:]])
    upper = np.array([float(x) for x in next(ln for ln in lines if ln.startswith("M ")).split()[1:]])
    data = model.createData()
    ref = pin.aba(model, data, np.asarray(q, float), np.asarray(v, float), np.asarray(tau, float))
    assert np.allclose(ddq, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max()), ("C++ ABA", ddq, ref)
    mref = pin.crba(model, data, np.asarray(q, float))
    mref = np.array([mref[i, k] for i in range(n) for k in range(i, n)])
    assert np.allclose(upper, mref, rtol=1e-12, atol=1e-12 * np.abs(mref).max()), ("C++ CRBA", upper, mref)
    return {"ABA": [t[0] for t in times], "CRBA": [t[1] for t in times],
            "compiler": f"{Path(cxx).name} -O3", "pinocchio": pin.__version__}


STUDY_CHILD = "import sys; from rnsfmu.bench import study_child; study_child(*sys.argv[1:])"


def study_child(engine: str, ssp_path: str) -> None:
    """In a child process: run the archive once through ``engine``; print as JSON the wall time of the run
    (loading, instantiating, stepping: the runner's ``simulate``, imports excluded), of its stepping loop alone, of
    the study's table made of its signals afterwards (``engines.to_table``: the family's derived columns; what
    ``engines.run_ssp`` adds), the stepping loop that ran, and the peak RSS."""
    import resource
    runs = {
        "reference": lambda: simulate(load_scenario("study1-rns"), progress=False),
        "fmpy-gs": lambda: run_archive(ssp_path, algorithm="gauss-seidel"),
        "fmpy-jacobi": lambda: run_archive(ssp_path, algorithm="jacobi"),
        "fmpy-simulate_ssp": lambda: simulate_ssp(ssp_path, stop_time=6.0, step_size=1e-3),
        "libcosim": lambda: simulate_libcosim(ssp_path),
        "libcosim-no-observer": lambda: _libcosim_bare(ssp_path),
    }
    if engine not in runs:
        raise SystemExit(f"unknown engine {engine!r}")
    t0 = time.perf_counter()           # imports excluded; loading, instantiating and stepping included
    result = runs[engine]()
    wall = time.perf_counter() - t0
    table = None
    if isinstance(result, RawResult):   # the SSP runners: the study's table of the signals, timed apart
        t1 = time.perf_counter()
        to_table(result)
        table = time.perf_counter() - t1
        raw = result
    else:
        raw = getattr(result, "raw", None)
    stepping = raw.wall_time if raw is not None and raw.wall_time > 0 else None   # the stepping loop alone
    print(json.dumps({"wall": wall, "stepping": stepping, "table": table, "loop": getattr(raw, "loop", None) or None,
                      "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))


class _Timed:
    def __init__(self, seconds):
        self.raw = type("Raw", (), {"wall_time": seconds})()


def _libcosim_bare(ssp_path):
    """libcosim's own cost: the .ssp loaded and stepped 6000 times with no observer (nothing recorded)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(str(ssp_path), step_size=1_000_000)
    t0 = time.perf_counter()
    if not ex.step(6000):
        raise RuntimeError("libcosim failed to step")
    return _Timed(time.perf_counter() - t0)


def _study_rows(ssp_path, repeats, engines):
    if not have_libcosim() and any(e.startswith("libcosim") for e in engines):
        print(f"bench: the libcosim rows are left out ({LIBCOSIM_MISSING})", file=sys.stderr)
        engines = [e for e in engines if not e.startswith("libcosim")]
    rows = {}
    for engine in engines:
        cmd = [sys.executable, "-c", STUDY_CHILD, engine, str(ssp_path)]
        if engine.startswith("libcosim") and shutil.which("taskset"):
            cmd = ["taskset", "-c", "0"] + cmd   # its thread pool dominates for FMUs this small
        walls, stepping, tables, loops, rss, error = [], [], [], set(), [], None
        for _ in range(repeats):
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                error = (res.stderr.strip().splitlines() or ["failed"])[-1]
                break
            data = json.loads(res.stdout.strip().splitlines()[-1])
            walls.append(data["wall"])
            if data["stepping"]:
                stepping.append(data["stepping"])
            if data.get("table") is not None:
                tables.append(data["table"])
            if data.get("loop"):
                loops.add(data["loop"])
            rss.append(data["maxrss_kb"])
        rows[engine] = {"walls": walls, "stepping": stepping, "table": tables, "loop": ", ".join(sorted(loops)) or None,
                        "maxrss_kb": max(rss) if rss else None, "error": error}
    return rows


PANDA_STUDY_TARGET = 30.0      # x real time, panda-rns through the fmpy runner (Gauss-Seidel): issue 21 item 3
SWEEP_TARGET = 1.8             # 2 workers' throughput over one worker's, on an idle machine: issue 21 item 4


def _sweep_rows(quick: bool) -> dict:
    """sweep.scaling of study1-rns (16 runs; quick: 4) on 1 and 2 workers, or why it could not run."""
    try:
        return sweep.scaling("study1-rns", ["surface.stiffness=log:2e4..1e5"], samples=4 if quick else 16,
                             workers=(1, 2))
    except Exception as exc:  # noqa: BLE001 - a row that says why (no Dask cluster here, ...)
        return {"error": f"{type(exc).__name__}: {exc}"}


def _panda_study_rows(fmu_dir, work, repeats):
    """panda-rns (15 s, 15000 steps of 3 FMUs, 7 joints) through the fmpy runner, as the study1-rns rows."""
    s = load_scenario("panda-rns")
    path = pack(s, build_fmus(s, fmu_dir), work / "ssp")
    rows = _study_rows(path, repeats, ["fmpy-gs", "libcosim"])
    for r in rows.values():
        r["steps"], r["seconds"] = s.n_samples, s.stop_time
    return rows


def run_bench(quick=False, json_path=None, engines=None, fmu_dir=None, out=sys.stdout) -> dict:
    """Run every row and print the table; returns the numbers (also written to ``json_path``)."""
    fmu_dir = Path(fmu_dir or Path("build") / "fmus")
    calls, repeats = (2000, 3) if quick else (200000, 7)
    fmus = build_all(fmu_dir)
    work = Path(tempfile.mkdtemp(prefix="rnsfmu-bench-"))
    result = {"machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                          "platform": platform.platform(), "casadi": ca.__version__,
                          "load_at_start": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
                          "date": time.strftime("%Y-%m-%d"), "clock": CLOCK}, "laws": {}}
    try:
        for kind in ("rns", "os"):
            result["laws"][f"{kind.upper()}-C law"] = _law_rows(kind, fmus, calls, repeats, work)
        result["laws"]["plant step 1 ms"] = _plant_rows(fmus, calls, repeats, work)
        result["pinocchio"] = _pinocchio_rows(calls, repeats, work)
        result["panda"] = _panda_rows(calls, repeats, work)
        engines = engines or ["fmpy-gs", "fmpy-jacobi", "fmpy-simulate_ssp", "libcosim", "libcosim-no-observer",
                              "reference"]
        from .families.planar.system import build_ssp
        ssp_path = build_ssp("study1-rns", fmu_dir, work / "ssp")
        result["study"] = _study_rows(ssp_path, 1 if quick else 3, engines)
        result["panda_study"] = _panda_study_rows(fmu_dir, work, 1 if quick else 3)
        result["sweep"] = _sweep_rows(quick)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print_table(result, out)
    if json_path:
        Path(json_path).write_text(json.dumps(result, indent=2))
    return result


def _study_lines(w, rows):
    for engine, r in rows.items():
        if r["error"] or not r["walls"]:
            w(f"{engine:<26}  failed: {r['error']}\n")
            continue
        steps, secs = r.get("steps", 6000), r.get("seconds", 6.0)
        med, spread = _stats(r["walls"])
        line = f"{engine:<26}{med:>8.3f}{spread:>7.0%}{steps / med:>9.0f}{secs / med:>7.1f}"
        if r.get("stepping"):
            st = _stats(r["stepping"])[0]
            line += f"{st:>12.3f}{steps / st:>9.0f}{secs / st:>7.1f}"
        else:
            line += f"{'':>12}{'':>9}{'':>7}"
        line += f"{(r['maxrss_kb'] or 0) / 1024:>8.0f}"
        line += f"{_stats(r['table'])[0]:>9.3f}" if r.get("table") else f"{'':>9}"
        w(line + (f"  {r['loop']}" if r.get("loop") else "") + "\n")


def print_table(result, out=sys.stdout):
    w = out.write
    m = result["machine"]
    load = f", load average {m['load_at_start']:.2f} at the start" if m.get("load_at_start") is not None else ""
    w(f"machine: {m['platform']}, {m['cpu_count']} cores, Python {m['python']}, CasADi {m['casadi']}{load}"
      f"{'; one evaluation: ' + m['clock'] if m.get('clock') else ''}\n\n")
    w(f"{'one evaluation':<22}{'route':<18}{'us/call':>10}{'spread':>9}{'x C':>9}\n")
    for row, routes in result["laws"].items():
        base = _stats(routes["C harness"])[0]
        for route, samples in routes.items():
            med, spread = _stats(samples)
            w(f"{row:<22}{route:<18}{med:>10.3f}{spread:>8.0%}{med / base:>9.1f}\n")
            row = ""
    pin_rows = result.get("pinocchio") or {}
    aba = _stats(pin_rows["ABA"])[0] if pin_rows.get("ABA") else None
    if result.get("panda"):
        w(f"\n{'Panda (7 joints)':<22}{'route':<18}{'us/call':>10}{'spread':>9}{'x C':>9}{'x ABA':>8}  target\n")
        if aba is None:
            w(f"{'Pinocchio C++':<22}unavailable: {pin_rows.get('unavailable', 'not run')}\n")
        else:
            for name in ("ABA", "CRBA"):
                med, spread = _stats(pin_rows[name])
                w(f"{'Pinocchio C++ ' + name:<22}{pin_rows['compiler']:<18}{med:>10.3f}{spread:>8.0%}{'':>9}"
                  f"{med / aba:>8.2f}  the yardstick (pin {pin_rows['pinocchio']}, same arm and state)\n")
    for row, routes in result.get("panda", {}).items():
        base = _stats(routes["C harness"])[0]
        name = row
        for route, samples in routes.items():
            med, spread = _stats(samples)
            ratio = f"{med / aba:>8.2f}" if aba else f"{'':>8}"
            target = ""
            if route in ("C harness", "C torque alone") and name in PANDA_ABA_TARGETS:
                goal = PANDA_ABA_TARGETS[name]
                target = f"<= {goal:g}x ABA: " + (("met" if med / aba <= goal else "MISSED") if aba else "no ABA")
            w(f"{row:<22}{route:<18}{med:>10.3f}{spread:>8.0%}{med / base:>9.2f}{ratio}  {target}\n")
            row = ""
    w(f"\n{'study1-rns (6 s, 6000 steps)':<26}{'wall s':>8}{'spread':>8}{'steps/s':>9}{'x RT':>7}"
      f"{'stepping s':>12}{'steps/s':>9}{'x RT':>7}{'RSS MB':>8}{'table s':>9}  loop\n")
    _study_lines(w, result.get("study", {}))
    if result.get("panda_study"):
        w(f"\n{'panda-rns (15 s, 15000 steps)':<26}{'wall s':>8}{'spread':>8}{'steps/s':>9}{'x RT':>7}"
          f"{'stepping s':>12}{'steps/s':>9}{'x RT':>7}{'RSS MB':>8}{'table s':>9}  loop\n")
        _study_lines(w, result["panda_study"])
        gs = result["panda_study"].get("fmpy-gs", {})
        if gs.get("walls"):
            rt = gs["seconds"] / _stats(gs["walls"])[0]
            w(f"target: fmpy-gs >= {PANDA_STUDY_TARGET:g}x real time (whole run): "
              f"{'met' if rt >= PANDA_STUDY_TARGET else 'MISSED'} ({rt:.1f}x)\n")
    _sweep_lines(w, result.get("sweep"))
    w("wall: loading, instantiating and stepping (the runner's simulate), in a child process (imports excluded); "
      "stepping: the master's stepping loop alone; table: the study's table made of the signals afterwards "
      "(engines.to_table, the family's derived columns), timed apart; loop: the fmpy runner's stepping loop "
      "(c or python).\n")


def _sweep_lines(w, sw) -> None:
    if not sw:
        return
    if sw.get("error"):
        w(f"\nsweep scaling: not run: {sw['error']}\n")
        return
    w(f"\n{'sweep of ' + sw['scenario'] + ' (' + str(sw['samples']) + ' runs)':<34}{'load':>6}{'wall s':>8}"
      f"{'runs/s':>8}{'x 1':>6}{'CPU s/run':>11}{'CPU runs/s':>12}{'x 1':>6}{'CPU share':>11}\n")
    for r in sw["rows"]:
        w(f"{str(r['workers']) + ' worker(s)':<34}{r['load']:>6.1f}{r['wall_seconds']:>8.2f}{r['runs_per_second']:>8.2f}"
          f"{r['speedup']:>6.2f}{r['mean_run_cpu_seconds']:>11.3f}{r['cpu_runs_per_second']:>12.2f}"
          f"{r['cpu_speedup']:>6.2f}{r['cpu_share']:>11.0%}\n")
    two = next((r for r in sw["rows"] if r["workers"] == 2), None)
    if two:
        w(f"target: 2 workers >= {SWEEP_TARGET:g}x one on an idle machine: wall {two['speedup']:.2f}x, CPU-based "
          f"{two['cpu_speedup']:.2f}x (CPU-based: workers / CPU s per run, what the workers give with a core each; "
          f"CPU share: the runs' CPU s over workers x wall s)\n")


BUILD_TARGETS = {"linux64": 60.0, "all": 180.0}   # s of wall time, the four FMUs of a 7-joint arm, idle 2 cores


def build_rows(arm: str = "panda", platforms=None, out_dir=None) -> dict:
    """Build the four FMUs of ``arm`` from scratch (a fresh folder: nothing reused) for ``platforms`` (default: this
    machine's) and time each step as the builder reports it: per FMU the C generation, the wall time of its
    compiles and each platform's compiler time (the sum over its compiler processes, which run in parallel), and
    the whole build's wall and CPU time (this process and its compilers), with the machine's load at the start."""
    if isinstance(platforms, str):
        platforms = builder.parse_platforms(platforms)
    platforms = builder.buildable(tuple(platforms) if platforms else builder.default_platforms())
    tmp = None
    if out_dir is None:
        tmp = out_dir = Path(tempfile.mkdtemp(prefix="rnsfmu-bench-build-"))
    collector = BuildProgress(enabled=False)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    cpu0, t0 = _cpu_seconds(), time.perf_counter()
    try:
        with builder.using_platforms(platforms), builder.reporting(collector):
            desc = arm_description(arm)
            build_arm(desc, Path(out_dir), name=desc.name)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    wall, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    key = "linux64" if tuple(platforms) == ("linux64",) else ("all" if set(platforms) == set(builder.PLATFORMS)
                                                               else None)
    return {"arm": arm, "joints": desc.n, "platforms": list(platforms), "jobs": builder.compile_jobs(),
            "load_at_start": load, "wall": wall, "cpu": cpu, "target": BUILD_TARGETS.get(key),
            "fmus": collector.builds}


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process and of its finished children (the compilers)."""
    import resource
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def print_build_rows(rows: dict, out=sys.stdout) -> None:
    w = out.write
    load = rows.get("load_at_start")
    load_text = f"{load:.2f}" if load is not None else "unknown"
    w(f"build of the {rows['arm']}'s four FMUs ({rows['joints']} joints) from scratch, {', '.join(rows['platforms'])}, "
      f"{rows['jobs']} compiler processes at once, load at start {load_text}\n")
    w(f"{'FMU':<34}{'total s':>9}{'C gen s':>9}{'compile s':>11}  per platform: its compiles' wall time summed "
      f"(they run in parallel; above the CPU time on a loaded machine)\n")
    for b in rows["fmus"]:
        per = ", ".join(f"{p} {s:.1f} s" for p, s in sorted(b.get("compile", {}).items()))
        w(f"{b['fmu']:<34}{b['seconds']:>9.1f}{b['codegen']:>9.1f}{b.get('compile_wall', 0):>11.1f}  {per}\n")
    line = f"{'all four':<34}{rows['wall']:>9.1f} s wall, {rows['cpu']:.1f} s CPU"
    if rows.get("target") is not None:
        line += f"; target <= {rows['target']:g} s wall on an idle 2-core machine: " + (
            "met" if rows["wall"] <= rows["target"] else "MISSED") + " (here, at this load)"
    w(line + "\n")


def _us(x: float) -> str:
    return f"{x:.3g} us" if x < 1000 else f"{x / 1000:.3g} ms"


def _clock_text(machine: dict) -> str:
    """How the run timed one evaluation (a JSON of before the CPU clocks has no ``clock``: the wall clock)."""
    return f", one evaluation in the {machine['clock']}" if machine.get("clock") else ""


def speed_markdown(result: dict, build: dict | None = None) -> str:
    """docs/speed.md from ``rnsfmu bench --json`` (and ``rnsfmu bench --build --json``'s "build"): the tables of the
    one run, medians with the ratios the text compares (``python -m rnsfmu.bench bench.json [build.json]``)."""
    m = result["machine"]
    load = m.get("load_at_start")
    load_text = f", load average {load:.1f} at the start" if load is not None else ""
    lines = ["# Speed", "",
             f"`rnsfmu bench --json bench.json` ({m.get('date', 'date not recorded')}; {m['platform']}, "
             f"{m['cpu_count']} cores{load_text}; Python {m['python']}, CasADi {m['casadi']}). Every row is measured "
             f"in the same run, the median over the repeats{_clock_text(m)}; the ratios within the run are what to "
             "compare (a shared "
             "machine moves every row by tens of percent from run to run). This page is generated from the JSON by "
             "`python -m rnsfmu.bench bench.json [build.json] > docs/speed.md`."]
    if load is not None and load > m["cpu_count"]:
        lines += ["", f"This run had a loaded machine (load average {load:.1f} on {m['cpu_count']} cores): the "
                      "absolute times are several times an idle machine's and the spread between repeats is large, "
                      "so the ratios within the run (each Panda row to Pinocchio's ABA, each route to the C harness) "
                      "are the figures to read; rerun on an idle machine for absolute ones."]
    if result.get("laws"):
        lines += ["", "## The planar laws and plant, by route", "",
                  "| one evaluation | " + " | ".join(next(iter(result["laws"].values()))) + " |",
                  "|---|" + "---|" * len(next(iter(result["laws"].values())))]
    for row, routes in result.get("laws", {}).items():
        base = _stats(routes["C harness"])[0]
        cells = [_us(_stats(v)[0]) + ("" if k == "C harness" else f" ({_stats(v)[0] / base:.1f}x)")
                 for k, v in routes.items()]
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    pin = result.get("pinocchio") or {}
    aba = _stats(pin["ABA"])[0] if pin.get("ABA") else None
    if result.get("panda"):
        lines += ["", "## The Panda (7 joints, 6-D pose task) against Pinocchio's C++ ABA", ""]
        if aba is None:
            lines.append(f"Pinocchio's C++ ABA: unavailable in this run ({pin.get('unavailable', 'not run')}).")
        else:
            crba = _stats(pin["CRBA"])[0]
            lines.append(f"The yardstick, compiled in the same run from the `pin` wheel's headers ({pin['compiler']}, "
                         f"Pinocchio {pin['pinocchio']}) for the same arm at the plant row's state: ABA "
                         f"{_us(aba)}, CRBA {_us(crba)} ({crba / aba:.2f}x ABA). Each row's C harness "
                         "(CasADi's generated C called in a loop, -O2 as the FMUs build it) as a multiple of ABA, the "
                         "target beside it, and the same C at -O1 and -O3. The plant step is 40 evaluations of "
                         "the dynamics (10 RK4 substeps of 4 stages; the last row is one, every option in): at 4x ABA "
                         "each would have to cost 0.1x ABA (Pinocchio's CRBA alone costs 0.25x):")
        lines += ["", "| Panda, one evaluation | C harness -O2 | x ABA | target | torque alone | -O1 | -O3 | "
                      "expanded (old) | CasADi from Python |", "|---|---|---|---|---|---|---|---|---|"]
        for row, routes in result["panda"].items():
            med = _stats(routes["C harness"])[0]
            goal = PANDA_ABA_TARGETS.get(row)

            def verdict_of(t, goal=goal):
                return "" if goal is None else (("met" if t / aba <= goal else "missed") if aba else "no ABA")
            verdict = f"<= {goal:g}x: {verdict_of(med)}" if goal is not None else ""
            if goal is not None and "C torque alone" in routes:
                verdict += f" (torque alone: {verdict_of(_stats(routes['C torque alone'])[0])})"

            def cell(route, routes=routes, med=med):
                return (f"{_us(_stats(routes[route])[0])} ({_stats(routes[route])[0] / med:.2f}x)"
                        if route in routes else "")
            tau = (f"{_us(_stats(routes['C torque alone'])[0])} ({_stats(routes['C torque alone'])[0] / aba:.2f}x ABA)"
                   if "C torque alone" in routes and aba else "")
            lines.append(f"| {row.removeprefix('Panda ')} | {_us(med)} | "
                         f"{f'{med / aba:.2f}' if aba else ''} | {verdict} | {tau} | {cell('C harness -O1')} | "
                         f"{cell('C harness -O3')} | {cell('C expanded (old)')} | {cell('CasADi Python')} |")
    for key, title in (("study", "study1-rns (6 s, 6000 steps)"), ("panda_study", "panda-rns (15 s, 15000 steps)")):
        rows = result.get(key) or {}
        if not rows:
            continue
        lines += ["", f"## Whole runs: {title}", "", "| engine | whole run (load, instantiate, step) | stepping loop "
                  "| the study's table after it | peak RSS |", "|---|---|---|---|---|"]
        for engine, r in rows.items():
            if r["error"] or not r["walls"]:
                lines.append(f"| {engine} | failed: {r['error']} | | | |")
                continue
            steps, secs = r.get("steps", 6000), r.get("seconds", 6.0)
            wall = _stats(r["walls"])[0]
            st = f"{steps / _stats(r['stepping'])[0]:,.0f} steps/s ({secs / _stats(r['stepping'])[0]:.1f}x real " \
                 "time)" if r.get("stepping") else ""
            if st and r.get("loop"):
                st += f", {r['loop']} loop"
            table = f"{_stats(r['table'])[0]:.2f} s" if r.get("table") else ""
            lines.append(f"| {engine} | {wall:.2f} s ({secs / wall:.1f}x real time) | {st} | {table} | "
                         f"{(r['maxrss_kb'] or 0) / 1024:.0f} MB |")
        if key == "panda_study" and rows.get("fmpy-gs", {}).get("walls"):
            rt = rows["fmpy-gs"]["seconds"] / _stats(rows["fmpy-gs"]["walls"])[0]
            lines += ["", f"Target: panda-rns through the fmpy runner >= {PANDA_STUDY_TARGET:g}x real time (whole "
                          f"run): {'met' if rt >= PANDA_STUDY_TARGET else 'missed'} ({rt:.1f}x)."]
    sw = result.get("sweep")
    if sw and not sw.get("error"):
        lines += ["", f"## Sweep scaling: {sw['samples']} runs of {sw['scenario']} on a Dask LocalCluster", "",
                  "Per worker count: the wall throughput, and the CPU-based one (workers / the mean CPU seconds of a "
                  "run inside its worker: what the workers give when each has a core to itself), and the CPU share "
                  "(the runs' CPU seconds over workers x wall seconds: below 100 % the machine was busy with other "
                  "work, which the wall figure pays and the CPU-based one does not). `sweep.scaling`.", "",
                  "| workers | load at start | wall s | runs/s | x one | CPU s per run | CPU-based runs/s | x one "
                  "| CPU share |", "|---|---|---|---|---|---|---|---|---|"]
        for r in sw["rows"]:
            lines.append(f"| {r['workers']} | {r['load']:.1f} | {r['wall_seconds']:.2f} | {r['runs_per_second']:.2f} "
                         f"| {r['speedup']:.2f} | {r['mean_run_cpu_seconds']:.3f} | {r['cpu_runs_per_second']:.2f} "
                         f"| {r['cpu_speedup']:.2f} | {r['cpu_share']:.0%} |")
        two = next((r for r in sw["rows"] if r["workers"] == 2), None)
        if two:
            lines += ["", f"Target: 2 workers >= {SWEEP_TARGET:g}x one on an idle machine: wall {two['speedup']:.2f}x, "
                          f"CPU-based {two['cpu_speedup']:.2f}x."]
    if build:
        load = build.get("load_at_start")
        lines += ["", f"## Build: the {build['arm']}'s four FMUs from scratch", "",
                  f"`rnsfmu bench --build --json build.json`: {', '.join(build['platforms'])}, {build['jobs']} "
                  f"compiler processes at once, load average {load:.1f} at the start: {build['wall']:.0f} s of wall "
                  f"time, {build['cpu']:.0f} s of CPU" + (f" (target <= {build['target']:g} s of wall time on an "
                                                          "idle 2-core machine: " + ("met" if build["wall"] <=
                                                                                     build["target"] else "missed")
                                                          + " here, at this load)." if build.get("target") else "."),
                  "", "| FMU | total s | C generation s | compile (wall) s | per platform: its compiles' wall time "
                      "summed |",
                  "|---|---|---|---|---|"]
        for b in build["fmus"]:
            per = ", ".join(f"{p} {v:.1f} s" for p, v in sorted(b.get("compile", {}).items()))
            lines.append(f"| {b['fmu']} | {b['seconds']:.1f} | {b['codegen']:.1f} | {b.get('compile_wall', 0):.1f} "
                         f"| {per} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":        # python -m rnsfmu.bench bench.json [build.json] > docs/speed.md
    if len(sys.argv) not in (2, 3):
        raise SystemExit("usage: python -m rnsfmu.bench BENCH.json [BUILD.json] > docs/speed.md")
    sys.stdout.write(speed_markdown(json.loads(Path(sys.argv[1]).read_text()),
                                    json.loads(Path(sys.argv[2]).read_text())["build"] if len(sys.argv) == 3
                                    else None))
