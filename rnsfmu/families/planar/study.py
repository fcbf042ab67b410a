"""The reference simulation: plant (fixed-step RK4) and controller (sampled, zero-order hold).

Small and independent of any FMU code; the FMU co-simulations must reproduce it (to 1e-9).

Time grid: t_k = k T (T the sampling period), k = 0 .. N, N = stop_time / T. Between two
samples the plant state x = [theta; theta_dot] is integrated with ``n_sub = round(T / substep)``
classical RK4 steps of length h = T / n_sub (``PlantSystem.functions()['rk4']``; the scenario
guarantees n_sub h = T within 1e-9), the torque held constant.

At every t_k (k = 0 .. N):

1. plant outputs at t_k: ``outputs(x_k, tau_prev)`` with tau_prev the torque applied over
   [t_{k-1}, t_k] (zero torque at t_0). Only ``base_force`` depends on the torque;
2. trajectory at t_k: x_des, v_des, a_des, f_des = ``trajectory(t_k, w)``;
3. controller at t_k: tau_cmd_k = ``controller(theta_k, theta_dot_k, f_normal_k, refs_k,
   base_force_k, c, p)`` (p = the arm part of the plant's q);
4. the torque applied over [t_k, t_{k+1}]:
   * no delay (Gauss-Seidel, ``delay=False``): tau_k = tau_cmd_k;
   * one-sample delay (Jacobi, ``delay=True``): tau_k = tau_cmd_{k-1} for k >= 1 and
     tau_0 = tau_cmd_0 (the master propagates the initial outputs during initialisation);
5. x_{k+1} = RK4^n_sub(x_k, tau_k) (not for k = N).

The row recorded at t_k holds t_k, theta_k, theta_dot_k, the EE position, the normal force,
the base force (under tau_{k-1}), ``tau`` = tau_k (applied over [t_k, t_{k+1}]; at t_N the value
that would be applied next), ``tau_cmd`` = tau_cmd_k, the controller's diagnostics
(cond_mobility, cond_coupling, kinetic_energy, x, v, force_error, F_B), the references, and
the null-space velocity norms |(I - J^+ J) theta_dot| (``nullspace_J``) and
|(I - M_Al^+ M_Al) theta_dot| (``nullspace_MAl``, M_Al of the RNS model with the plant's m0) and
OS-C's null-space velocity in the kinetic-energy metric |(I - J_M# J) theta_dot|_M (``nullspace_JM``).

Steps 1-5 are ONE casadi Function (``sample_function``) of (x_k, tau_{k-1}, tau_cmd_{k-1},
use_previous, t_k, q, c, w), the substeps unrolled, so Python loops N + 1 times (``sample_loop``, the loop of the
spatial and flexible-base reference simulations too).

A run is unstable when a row or the next state holds NaN/Inf, |theta_dot| (2-norm) exceeds
1e3 rad/s or max|tau_cmd| exceeds 1e7 N m: ``UnstableRun`` is raised, naming the time and the
quantity; it carries the rows up to and including the offending sample (``.table``).
"""
from __future__ import annotations

import functools
import math
import time

import casadi as ca
import numpy as np

from ...controller.laws import Controller
from ...controller.trajectory import build_trajectory
from ...metrics import Table, at
from ...plant import PlanarRNSModel
from ...sampling import sample_loop
from ...scenarios import Scenario, plant_system





@functools.lru_cache(maxsize=None)
def nullspace_function(arm_name: str = "paper3r") -> ca.Function:
    """nullspace(theta, theta_dot, p) -> |(I - J^+ J) theta_dot|, |(I - M_Al^+ M_Al) theta_dot|, |(I - J_M# J) theta_dot|_M.

    The third is OS-C's null-space velocity in the kinetic-energy metric: J_M# = M^-1 J^T (J M^-1 J^T)^-1
    the dynamically consistent inverse, |y|_M = sqrt(y^T M y).
    """
    arm = plant_system(arm_name).arm
    n = arm.n
    th, thd, p = ca.SX.sym("theta", n), ca.SX.sym("theta_dot", n), ca.SX.sym("p", arm.np)
    t = PlanarRNSModel(arm).terms(th, thd, p)
    I = ca.DM.eye(n)
    J, M_Al = t["J"], t["M_Al"]
    PJ = I - J.T @ ca.solve(J @ J.T, J)
    PA = I - M_Al.T @ ca.solve(M_Al @ M_Al.T, M_Al)
    M = arm.mass_matrix(th, p)
    Minv_JT = ca.solve(M, J.T)
    PM = I - Minv_JT @ ca.solve(J @ Minv_JT, J)
    yM = PM @ thd
    return ca.Function("nullspace", [th, thd, p], [ca.norm_2(PJ @ thd), ca.norm_2(PA @ thd),
                                                   ca.sqrt(ca.dot(yM, M @ yM))],
                       ["theta", "theta_dot", "p"], ["nullspace_J", "nullspace_MAl", "nullspace_JM"])


@functools.lru_cache(maxsize=None)
def controller_function(kind: str, arm_name: str = "paper3r") -> ca.Function:
    return Controller(plant_system(arm_name).arm, kind).function()


@functools.lru_cache(maxsize=None)
def sample_function(kind: str, n_substeps: int, n_waypoints: int, arm_name: str = "paper3r") -> ca.Function:
    """One sample interval: (x, tau_prev, tau_cmd_prev, use_previous, t, q, c, w, h) -> (row, x_next, tau, tau_cmd).

    ``row`` follows ``record_columns`` without its first column t.
    """
    plant = plant_system(arm_name)
    n, arm = plant.n, plant.arm
    F = plant.functions()
    ctrl = controller_function(kind, arm_name)
    traj = build_trajectory(n_waypoints)
    null = nullspace_function(arm_name)
    x, tau_prev, tau_cmd_prev = ca.SX.sym("x", 2 * n), ca.SX.sym("tau_prev", n), ca.SX.sym("tau_cmd_prev", n)
    use_prev, t, h = ca.SX.sym("use_previous"), ca.SX.sym("t"), ca.SX.sym("h")
    q, c = ca.SX.sym("q", plant.nq), ca.SX.sym("c", ctrl.size1_in("c"))
    w = ca.SX.sym("w", traj.size1_in("w"))
    p = q[:arm.np]
    out = F["outputs"].call({"x": x, "tau": tau_prev, "q": q})
    ref = traj.call({"t": t, "w": w})
    cin = {"theta": out["theta"], "theta_dot": out["theta_dot"], "f_meas": out["f_normal"],
           "x_des": ref["x_des"], "v_des": ref["v_des"], "a_des": ref["a_des"], "f_des": ref["f_des"],
           "base_force": out["base_force"], "c": c, "p": p}
    co = ctrl.call(cin)
    tau_cmd = co["tau"]
    tau, x_next = hold_and_step(F["rk4"], x, tau_cmd, tau_cmd_prev, use_prev, q, h, n_substeps)
    row = ca.vertcat(*planar_row(out, co, ref, tau, null, p))
    names = ["x", "tau_prev", "tau_cmd_prev", "use_previous", "t", "q", "c", "w", "h"]
    return ca.Function("sample", [x, tau_prev, tau_cmd_prev, use_prev, t, q, c, w, h],
                       [row, x_next, tau, tau_cmd], names, ["row", "x_next", "tau", "tau_cmd"])


def hold_and_step(rk4: ca.Function, x, tau_cmd, tau_cmd_prev, use_prev, q, h, n_substeps: int):
    """Steps 4 and 5 of the module docstring (SX or MX): (tau_k, x_{k+1}), tau_k = tau_cmd_prev when
    ``use_prev`` > 0.5 (the one-sample delay) else tau_cmd, x_{k+1} after ``n_substeps`` RK4 steps of ``h``."""
    tau = ca.if_else(use_prev > 0.5, tau_cmd_prev, tau_cmd)
    x_next = x
    for _ in range(int(n_substeps)):
        x_next = rk4(x_next, tau, q, h)
    return tau, x_next


def planar_row(out: dict, co: dict, ref: dict, tau, null: ca.Function, p) -> list:
    """The pieces of a planar row (``record_columns`` after t) from the plant's outputs ``out``, the controller's
    ``co``, the trajectory's ``ref``, the applied torque and ``nullspace_function`` at the plant's arm ``p``."""
    nJ, nA, nM = null(out["theta"], out["theta_dot"], p)
    return [out["theta"], out["theta_dot"], out["ee_pos"], out["f_normal"], out["base_force"], tau, co["tau"],
            co["cond_mobility"], co["cond_coupling"], co["kinetic_energy"], co["x"], co["v"],
            co["force_error"], co["F_B"], ref["x_des"], ref["v_des"], ref["a_des"], ref["f_des"],
            ca.norm_2(out["theta_dot"]), nJ, nA, nM]


def simulate(scenario: Scenario, delay: bool | None = None, progress: bool = True, label: str | None = None) -> Table:
    """Run ``scenario`` (``delay`` overrides the scenario's) and return the recorded table (N + 1 rows).

    Raises ``UnstableRun`` (with the partial table) when the run diverges.
    """
    s = scenario
    if s.model is not None:
        from ...scenarios import ScenarioError
        raise ScenarioError(f"scenario {s.name!r}: the reference simulation runs the controller on the plant's own "
                            f"arm model; a model.NAME override (model error) needs --engine fmpy")
    delay = s.delay if delay is None else bool(delay)
    plant = plant_system(s.arm)
    n = plant.n
    fn = sample_function(s.controller, s.n_substeps, s.n_waypoints, s.arm)
    columns = record_columns(n, [("xyz"[i]) for i in plant.desc.plane])
    h = s.sampling_period / s.n_substeps   # equal substeps, as the FMU wrapper takes them (= substep within 1e-9)
    q, c, w = ca.DM(np.asarray(s.q)), ca.DM(np.asarray(s.c)), ca.DM(np.asarray(s.w))
    return sample_loop(s, columns, n, delay, ca.DM(np.asarray(s.x0)),
                       lambda x, tau_prev, tau_cmd_prev, use_prev, t: fn(x, tau_prev, tau_cmd_prev, use_prev, t,
                                                                          q, c, w, h),
                       progress=progress, label=label)






def run(scenario: Scenario, out_dir=None, delay: bool | None = None, progress: bool = True) -> Table:
    """The engine function of the reference simulation (registered as ``reference`` in the CLI)."""
    del out_dir   # the reference engine writes no files of its own
    return simulate(scenario, delay=delay, progress=progress)


def timed(scenario: Scenario, **opts) -> tuple[Table, float]:
    t0 = time.perf_counter()
    table = simulate(scenario, **opts)
    return table, time.perf_counter() - t0


def record_columns(n: int = 3, axes=("x", "z")) -> list[str]:
    a, b = axes
    cols = ["t"] + [f"theta[{i}]" for i in range(1, n + 1)] + [f"theta_dot[{i}]" for i in range(1, n + 1)]
    cols += [f"ee_{a}", f"ee_{b}", "f_normal", f"base_force_{a}", f"base_force_{b}"]
    cols += [f"tau[{i}]" for i in range(1, n + 1)] + [f"tau_cmd[{i}]" for i in range(1, n + 1)]
    cols += ["cond_mobility", "cond_coupling", "kinetic_energy", "x", "v", "force_error", f"F_B_{a}", f"F_B_{b}"]
    cols += ["x_des", "v_des", "a_des", "f_des", "qd_norm", "nullspace_J", "nullspace_MAl", "nullspace_JM"]
    return cols


# The null-space velocity and fit window used for each controller (see NULLSPACE_NOTE).
NULLSPACE_COLUMN = {"rns": "nullspace_MAl", "os": "nullspace_J"}     # nullspace_qd_* [rad/s]


DECAY_COLUMN = {"rns": "nullspace_MAl", "os": "nullspace_JM"}         # nullspace_decay_rate


NOISE_FLOOR = 1e-8            # relative to the initial value: samples below it are left out of the fit


NULLSPACE_NOTE = """\
Null-space velocity of study 2 (the figure each controller's damping acts on; K = k_null):
* RNS-C, (23): y = (I - M_Al^+ M_Al) theta_dot, Euclidean norm (``nullspace_MAl``). The closed
  loop is theta_dd = theta_dd_p + P(-K theta_dot) with P theta_dd_p = 0 and P orthogonal, so
  y^T P_dot y = 0 and d|y|/dt = -K |y| up to terms in (I - P) theta_dot (tiny here).
* OS-C, (6): y = (I - J_M# J) theta_dot (J_M# the dynamically consistent inverse), in the
  kinetic-energy metric |y|_M = sqrt(y^T M y) (``nullspace_JM``): by the skew symmetry of
  M_dot - 2C, d/dt(y^T M y / 2) = -K y^T M y up to terms in J theta_dot, so this norm decays at K,
  while the Euclidean |(I - J^+ J) theta_dot| of the same run decays at 0.5 .. 1.7 1/s, reaching K
  only after ~4 s (measured). With the EE held, the J- and M_Al-null-space Euclidean norms both
  equal |theta_dot| to ~1e-6 m0 being large, so choosing between those two does not matter; the
  metric does.
nullspace_qd_0/_1s/_end are Euclidean norms in rad/s (OS-C: |(I - J^+ J) theta_dot|); the decay
rate is minus the least-squares slope of log(norm) over the whole run (both norms are
exponential from t = 0 at this rate within 0.2 %), samples below NOISE_FLOOR times the initial
value left out (none in the studies: the norms end near 5e-3)."""


def compute_metrics(table: Table, kind: str | None = None, half_cycle_time: float | None = None,
                    study2: bool | None = None, force_settle_time: float = 1.0) -> dict[str, float]:
    """The figures of design page Sec. 7 (SI units, plain floats).

    ``kind`` ("rns"/"os") picks the null-space velocity of study 2 (NULLSPACE_COLUMN; default: "rns" if the
    F_B columns are non-zero, else "os"); ``half_cycle_time`` defaults to the first time
    |x_des| is largest (or the middle of the run when x_des is identically 0); ``study2`` (the null-space
    figures) defaults to "x_des and f_des are identically zero".
    """
    t = table["t"]
    qd = table.group("theta_dot")
    qd_norm = np.linalg.norm(qd, axis=1)
    x_des = table["x_des"]
    if half_cycle_time is None:
        half_cycle_time = float(t[int(np.argmax(np.abs(x_des)))]) if np.any(x_des != 0) else float(
            0.5 * (t[0] + t[-1]))
    i_pk = int(np.argmax(qd_norm))
    f_err = np.abs(table["f_des"] - table["f_normal"])
    after = t >= force_settle_time - 1e-9
    tau = table.group("tau")
    ke = table["kinetic_energy"]
    m = {
        "peak_qd_norm": float(qd_norm[i_pk]),
        "peak_qd_time": float(t[i_pk]),
        "residual_qd_norm": float(qd_norm[-1]),
        "half_cycle_qd_norm": at(t, qd_norm, half_cycle_time),
        "max_tangential_error": float(np.max(np.abs(x_des - table["x"]))),
        "max_force_error": float(np.max(f_err)),
        "max_force_error_after_1s": float(np.max(f_err[after])) if np.any(after) else math.nan,
        "max_cond_mobility": float(np.max(table["cond_mobility"])),
        "max_cond_coupling": float(np.max(table["cond_coupling"])),
        "kinetic_energy_half_cycle": at(t, ke, half_cycle_time),
        "max_kinetic_energy": float(np.max(ke)),
        "max_abs_tau": float(np.max(np.abs(tau))),
    }
    if study2 is None:
        study2 = bool(np.all(x_des == 0) and np.all(table["f_des"] == 0))
    if study2:
        m.update(nullspace_metrics(table, kind))
    return m


def nullspace_metrics(table: Table, kind: str | None = None) -> dict[str, float]:
    """Study 2's figures; the null-space velocity of controller ``kind`` is defined in NULLSPACE_NOTE."""
    t = table["t"]
    if kind is None:
        fb = [c for c in table.columns if c.startswith("F_B_")]
        kind = "rns" if any(np.any(table[c] != 0) for c in fb) else "os"
    y = table[DECAY_COLUMN[kind]]
    sel = np.isfinite(y) & (y > NOISE_FLOOR * y[0])
    if np.count_nonzero(sel) >= 2:
        slope = np.polyfit(t[sel], np.log(y[sel]), 1)[0]
    else:
        slope = math.nan
    y = table[NULLSPACE_COLUMN[kind]]
    ee = np.column_stack([table[c] for c in table.columns if c.startswith("ee_")])
    err = np.linalg.norm(ee - ee[0], axis=1)
    return {
        "nullspace_qd_0": float(y[0]),
        "nullspace_qd_1s": at(t, y, t[0] + 1.0),
        "nullspace_qd_end": float(y[-1]),
        "nullspace_decay_rate": float(-slope),
        "max_ee_error": float(np.max(err)),
        "final_ee_error": float(err[-1]),
    }
