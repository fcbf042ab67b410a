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
import time

import casadi as ca
import numpy as np

from .controller.laws import Controller
from .controller.trajectory import build_trajectory
from .metrics import Table, record_columns
from .plant import PlanarRNSModel
from .progress import Progress
from .scenarios import Scenario, plant_system

MAX_QD = 1.0e3      # rad/s
MAX_TAU = 1.0e7     # N m


class UnstableRun(RuntimeError):
    """The run diverged; ``.time``, ``.quantity`` and the partial ``.table`` say where and how."""

    def __init__(self, message: str, time: float, quantity: str, table: Table | None = None):
        super().__init__(message)
        self.time, self.quantity, self.table = time, quantity, table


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
        from .scenarios import ScenarioError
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


def sample_loop(s, columns: list[str], n: int, delay: bool, x0, sample, record=None, finish=None,
                progress: bool = True, label: str | None = None) -> Table:
    """The sampling loop of every reference simulation (planar, spatial, flexible base): the module docstring's
    time grid, zero-order hold and delay rule, N + 1 rows of ``columns``.

    ``sample(x, tau_prev, tau_cmd_prev, use_previous, t) -> (row, x_next, tau, tau_cmd)``: one sample interval
    (a family's ``sample_function`` with its scenario arguments bound); ``x0`` the plant state at t_0.
    ``record(data_k, row)`` writes the row into ``data_k`` (the table's row k, t already set; default: the
    columns after t); ``finish(data)`` completes the rows in place (the partial ones of an unstable run too).
    Raises ``UnstableRun`` (with the partial table) when the run diverges.
    """
    N, T = s.n_samples, s.sampling_period
    data = np.full((N + 1, len(columns)), np.nan)
    x = x0
    tau_prev = ca.DM.zeros(n)          # the torque applied over [t_{k-1}, t_k]; zero before t_0
    tau_cmd_prev = ca.DM.zeros(n)
    i_qd = slice(1 + n, 1 + 2 * n)
    i_cmd = columns.index("tau_cmd[1]")
    with Progress(N + 1, label=label or s.name, enabled=progress) as bar:
        for k in range(N + 1):
            t = k * T
            use_prev = 1.0 if (delay and k > 0) else 0.0
            row, x_next, tau, tau_cmd = sample(x, tau_prev, tau_cmd_prev, use_prev, t)
            data[k, 0] = t
            if record is None:
                data[k, 1:] = np.asarray(row).ravel()
            else:
                record(data[k], row)
            reason = _instability(data[k], columns, i_qd, i_cmd, n, np.asarray(x_next).ravel() if k < N else None)
            if reason is not None:
                part = data[:k + 1].copy()
                if finish is not None:
                    finish(part)
                raise UnstableRun(f"{s.name}: unstable run at t = {t:.4f} s: {reason}", t, reason,
                                  Table(columns, part))
            x, tau_prev, tau_cmd_prev = x_next, tau, tau_cmd
            bar.update(k + 1)
    if finish is not None:
        finish(data)
    return Table(columns, data)


def _instability(row, columns, i_qd, i_cmd, n, x_next):
    if not np.all(np.isfinite(row)):
        bad = [columns[i] for i in np.flatnonzero(~np.isfinite(row))]
        return f"non-finite {', '.join(bad[:4])}{' ...' if len(bad) > 4 else ''}"
    qd = float(np.linalg.norm(row[i_qd]))
    if qd > MAX_QD:
        return f"|theta_dot| = {qd:.4g} rad/s > {MAX_QD:g}"
    tau = float(np.max(np.abs(row[i_cmd:i_cmd + n])))
    if tau > MAX_TAU:
        return f"|tau| = {tau:.4g} N m > {MAX_TAU:g}"
    if x_next is not None and not np.all(np.isfinite(x_next)):
        return "non-finite plant state after the sample interval"
    return None


def run(scenario: Scenario, out_dir=None, delay: bool | None = None, progress: bool = True) -> Table:
    """The engine function of the reference simulation (registered as ``reference`` in the CLI)."""
    del out_dir   # the reference engine writes no files of its own
    return simulate(scenario, delay=delay, progress=progress)


def timed(scenario: Scenario, **opts) -> tuple[Table, float]:
    t0 = time.perf_counter()
    table = simulate(scenario, **opts)
    return table, time.perf_counter() - t0
