"""The spatial study: its recorded columns, its reference simulation and its figures (design of docs/spatial-study.md).

Reference simulation: the same time grid, zero-order hold and one-sample-delay rule as the planar
``rnsfmu.families.planar.study`` (read its docstring); one sample interval is one casadi Function (MX) that calls the
plant's ``loop_outputs`` and ``substep`` (``TablePlant``: ``outputs`` and ``rk4`` with the robot loop's held
FCI compensation, ticked at each substep's start time t_k + i h as the plant FMU's doStep does), the path and the
task controller (``SpatialTaskController``, with its integrators: the state carries them beside the plant's,
stepped as the controller FMU's doStep does), the very functions the FMUs are generated from.

Columns (SI units): t; theta[k]; theta_dot[k]; ee_x, ee_y, ee_z (TCP); f_normal; base_force_*, base_moment_*
(plant, under the previous torque); tau[k] (applied over [t_k, t_k+1]); tau_cmd[k]; saturated, cond_mobility,
kinetic_energy, position_error, orientation_error, force_error, F_B_force_*, F_B_moment_* (controller);
p_des_*, v_des_*, a_des_*, f_des (path); qd_norm = |theta_dot|; cond_position = cond of the 3x3 translational
block of J M^-1 J^T (the plant's arm; unit-consistent, unlike the 6x6 tensor).
"""
from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from ...controller.path import build_path, segment_ends
from ...controller.spatial_task import NZ
from ...metrics import Table
from ...metrics import at
from ...sampling import sample_loop
from .scenarios import table_plant, task_controller

XYZ = "xyz"


def record_columns(n: int) -> list[str]:
    j = lambda name: [f"{name}[{k}]" for k in range(1, n + 1)]          # noqa: E731
    v = lambda name: [f"{name}_{a}" for a in XYZ]                       # noqa: E731
    return (["t"] + j("theta") + j("theta_dot") + v("ee") + ["f_normal"] + v("base_force") + v("base_moment")
            + j("tau") + j("tau_cmd") + ["saturated", "damping_active", "damping_factor", "cond_mobility", "kinetic_energy", "position_error",
                                         "orientation_error", "force_error"] + v("F_B_force") + v("F_B_moment")
            + v("p_des") + v("v_des") + v("a_des") + ["f_des", "qd_norm", "cond_position"])


@functools.lru_cache(maxsize=None)
def sample_function(arm: str, kind: str, n_substeps: int, n_segments: int) -> ca.Function:
    """(x, tau_prev, tau_cmd_prev, use_previous, t, q, c, w, p, h) -> (row, x_next, tau, tau_cmd); row without
    t, qd_norm and cond_position (added afterwards from the whole run)."""
    plant = table_plant(arm)
    n = plant.n
    F = plant.functions()
    ctrl = task_controller(arm, kind)
    law, z_step = ctrl.function(integral=True), ctrl.integrator_step()
    path = build_path(n_segments)
    # x = [plant state (2n); the robot loop's held FCI compensation r (TablePlant.n_loop); the controller's
    # integrators z (NZ)]: r as the plant FMU's substeps tick it, z_{k+1} = clamp(z_k + T z_rate_k) as the
    # controller FMU's doStep
    nr = plant.n_loop
    xa, tau_prev, tau_cmd_prev = ca.MX.sym("x", 2 * n + nr + NZ), ca.MX.sym("tau_prev", n), ca.MX.sym("tau_cmd_prev", n)
    x, z = xa[:2 * n + nr], xa[2 * n + nr:]
    use_prev, t, h = ca.MX.sym("use_previous"), ca.MX.sym("t"), ca.MX.sym("h")
    q, c = ca.MX.sym("q", plant.nq), ca.MX.sym("c", law.size1_in("c"))
    w, p = ca.MX.sym("w", path.size1_in("w")), ca.MX.sym("p", plant.arm.np)
    out = F["loop_outputs"].call({"xr": x, "tau": tau_prev, "q": q})
    ref = path.call({"t": t, "w": w})
    base = out["base_wrench"]
    co = law.call({"theta": out["theta"], "theta_dot": out["theta_dot"], "f_meas": out["f_normal"],
                   "p_des": ref["p_des"], "v_des": ref["v_des"], "a_des": ref["a_des"], "f_des": ref["f_des"],
                   "base_wrench": base, "c": c, "p": p, "z": z})
    tau_cmd = co["tau"]
    tau = ca.if_else(use_prev > 0.5, tau_cmd_prev, tau_cmd)            # refsim.hold_and_step, with the substeps' t
    x_next = x
    for i in range(int(n_substeps)):
        x_next = F["substep"](x_next, tau, q, t + i * h, h)
    x_next = ca.vertcat(x_next, z_step(z, co["z_rate"], h * n_substeps, c))
    row = ca.vertcat(out["theta"], out["theta_dot"], out["ee_pos"], out["f_normal"], base, tau, tau_cmd,
                     co["saturated"], co["damping_active"], co["damping_factor"], co["cond_mobility"], co["kinetic_energy"], co["position_error"],
                     co["orientation_error"], co["force_error"], co["F_B"], ref["p_des"], ref["v_des"],
                     ref["a_des"], ref["f_des"])
    names = ["x", "tau_prev", "tau_cmd_prev", "use_previous", "t", "q", "c", "w", "p", "h"]
    return ca.Function("spatial_sample", [xa, tau_prev, tau_cmd_prev, use_prev, t, q, c, w, p, h],
                       [row, x_next, tau, tau_cmd], names, ["row", "x_next", "tau", "tau_cmd"])


@functools.lru_cache(maxsize=None)
def _mobility_block(arm: str) -> ca.Function:
    plant = table_plant(arm)
    th, p = ca.SX.sym("theta", plant.n), ca.SX.sym("p", plant.arm.np)
    kin = plant.arm.kinematics(th, p)
    M = plant.arm.mass_matrix(th, p, kin)
    Jv = kin.J6[0:3, :]
    return ca.Function("mobility_position", [th, p], [Jv @ ca.solve(M, Jv.T)], ["theta", "p"], ["A"])


def add_derived(table_cols: list[str], data: np.ndarray, arm: str, p_arm) -> None:
    """Fill qd_norm and cond_position of ``data`` in place (p_arm: the plant's arm parameters)."""
    n = table_plant(arm).n
    th = data[:, [table_cols.index(f"theta[{k}]") for k in range(1, n + 1)]]
    qd = data[:, [table_cols.index(f"theta_dot[{k}]") for k in range(1, n + 1)]]
    data[:, table_cols.index("qd_norm")] = np.linalg.norm(qd, axis=1)
    if len(data) == 0:
        return
    A = np.array(_mobility_block(arm).map(len(data))(th.T, np.tile(np.asarray(p_arm)[:, None], (1, len(data)))))
    A = A.reshape(3, len(data), 3).transpose(1, 0, 2)
    ev = np.linalg.eigvalsh(A)
    with np.errstate(divide="ignore", invalid="ignore"):
        data[:, table_cols.index("cond_position")] = ev[:, -1] / ev[:, 0]


def simulate(s, delay: bool | None = None, progress: bool = True, label: str | None = None) -> Table:
    """The reference run of the spatial scenario ``s`` (N + 1 rows; ``refsim.sample_loop``); ``UnstableRun`` when
    it diverges."""
    delay = s.delay if delay is None else bool(delay)
    n = len(s.theta0)
    fn = sample_function(s.arm, s.controller, s.n_substeps, s.n_segments)
    columns = record_columns(n)
    h = s.sampling_period / s.n_substeps
    width = len(columns) - 3
    q, c, w, p = (ca.DM(np.asarray(v)) for v in (s.q, s.c, s.w, s.p))
    i_qd = slice(1 + n, 1 + 2 * n)

    def record(data_k, row):
        data_k[1:1 + width] = np.asarray(row).ravel()
        data_k[-2] = float(np.linalg.norm(data_k[i_qd]))
        data_k[-1] = 0.0                       # cond_position: from the whole run (finish)

    # the robot loop's r from the plant at theta0, the controller's integrators at 0
    r0 = table_plant(s.arm).functions()["loop_init"](ca.DM(np.asarray(s.x0)[:n]), q)
    x0 = ca.vertcat(ca.DM(np.asarray(s.x0)), r0, ca.DM.zeros(NZ))
    return sample_loop(s, columns, n, delay, x0,
                       lambda x, tau_prev, tau_cmd_prev, use_prev, t: fn(x, tau_prev, tau_cmd_prev, use_prev, t,
                                                                          q, c, w, p, h),
                       record, lambda data: add_derived(columns, data, s.arm, s.q[:s.arm_np]), progress, label)


# --------------------------------------------------------------------------- figures (design Sec. 6)

def check_times(s) -> list[float]:
    """0.25 s after the end of every arc or line segment that ends within the run."""
    names = list(s.trajectory_names)
    ends = segment_ends(s.w, s.n_segments)
    kinds = [s.w[names.index(f"seg{i}.kind")] for i in range(1, s.n_segments + 1)]
    return [float(e) + 0.25 for e, k in zip(ends, kinds) if k > 0 and e + 0.25 <= s.stop_time + 1e-9]


def compute_metrics(table: Table, s) -> dict[str, float]:
    """The figures of the spatial study (SI units, plain floats); per check time k: ``..._k``."""
    desc = table_plant(s.arm).desc
    t = table["t"]
    th, qd = table.group("theta"), table.group("theta_dot")
    qd_norm = table["qd_norm"]
    tau = table.group("tau_cmd")
    ke = table["kinetic_energy"]
    f_err = np.abs(table["f_des"] - table["f_normal"])
    after = t >= 1.0 - 1e-9
    tau_lim = np.array([j.effort for j in desc.joints])
    qd_lim = np.array([j.velocity for j in desc.joints])
    lo, hi = np.array([j.lower for j in desc.joints]), np.array([j.upper for j in desc.joints])
    drift = np.linalg.norm(th - np.asarray(s.theta0), axis=1)
    out_of_range = np.maximum(lo - th, th - hi)
    finite = bool(np.all(np.isfinite(table.data)))
    m = {
        "max_position_error": float(np.max(table["position_error"])),
        "max_orientation_error": float(np.max(table["orientation_error"])),
        "max_force_error_after_1s": float(np.max(f_err[after])) if np.any(after) else math.nan,
        "peak_qd_norm": float(np.max(qd_norm)),
        "peak_qd_time": float(t[int(np.argmax(qd_norm))]),
        "final_drift": float(drift[-1]),
        "max_kinetic_energy": float(np.max(ke)),
        "max_tau_ratio": float(np.max(np.abs(tau) / tau_lim)) if np.all(np.isfinite(tau_lim)) else math.nan,
        "max_qd_ratio": float(np.max(np.abs(qd) / qd_lim)) if np.all(np.isfinite(qd_lim)) else math.nan,
        "max_range_excess": float(max(0.0, np.max(out_of_range))) if np.all(np.isfinite(lo)) else math.nan,
        "max_cond_position": float(np.max(table["cond_position"])),
        "max_cond_mobility": float(np.max(table["cond_mobility"])),
        "finite": float(finite),
    }
    for i, tc in enumerate(check_times(s), start=1):
        m[f"qd_norm_{i}"] = at(t, qd_norm, tc)
        m[f"drift_{i}"] = at(t, drift, tc)
        m[f"kinetic_energy_{i}"] = at(t, ke, tc)
    return m
