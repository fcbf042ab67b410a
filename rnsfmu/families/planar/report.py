"""The planar studies' report: the comparison table (ours beside the paper's figures) and the plots like the
paper's Figs. 4-8 (docs/planar-study.md).

Input everywhere: ``runs``, a dict scenario name -> ``rnsfmu.report.Run`` (the resolved scenario, the recorded
table or None if the run failed, its metrics, an error message).
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import casadi as ca
import numpy as np

from ...report import (COND_COUPLING, FORCE_AFTER_1S, HALF_CYCLE_QD, MAX_KE, MAX_TAU, PEAK_QD, RUN_SECONDS, T_PEAK, Run,
                       format_runs, log_floor, metric, positive, pyplot, save)
from ...scenarios import Scenario, plant_system


# The paper's Sec. 5.3.1 figures (the +-45 deg study; its arc centre and timing are not given, so
# they are shown beside both arc amplitudes of study 1). Nothing numeric is given for study 2.
PAPER = {
    "study1-os": {"peak_qd_norm": 4.22, "residual_qd_norm": 0.87604},
    "study1-rns": {"peak_qd_norm": 0.73, "residual_qd_norm": 0.2616},
    "study1-rns21": {"residual_qd_norm": 1e-4},
}


PAPER["study1-os-90"] = PAPER["study1-os"]


PAPER["study1-rns-90"] = PAPER["study1-rns"]


PAPER["study1-rns21-90"] = PAPER["study1-rns21"]


PAPER_NOTES = {"study1-rns21": "~", "study1-rns21-90": "~"}   # "of the order of 1e-4"


def _paper(key):
    def get(run):
        v = PAPER.get(run.scenario.name, {}).get(key)
        return None if v is None else PAPER_NOTES.get(run.scenario.name, "") + f"{v:.4g}"
    return get


# (title, [(header, unit, getter(run) -> value or None, format)]): each group one table of at most WIDTH columns
GROUPS = [
    ("joint space (study 1): |qd| beside the paper's figures, at the half cycle T/2", [
        PEAK_QD,
        ("paper", "rad/s", _paper("peak_qd_norm"), "{}"),
        T_PEAK,
        ("resid|qd|", "rad/s", metric("residual_qd_norm"), "{:.4g}"),
        ("paper", "rad/s", _paper("residual_qd_norm"), "{}"),
        HALF_CYCLE_QD,
        ("KE(T/2)", "J", metric("kinetic_energy_half_cycle"), "{:.3g}"),
        MAX_KE,
    ]),
    ("conditioning, effort and tracking", [
        ("cond(JM-1JT)", "", metric("max_cond_mobility"), "{:.3g}"),
        COND_COUPLING,
        MAX_TAU,
        ("max|dx|", "m", metric("max_tangential_error"), "{:.2e}"),
        ("max|df|", "N", metric("max_force_error"), "{:.2e}"),
        FORCE_AFTER_1S,
        RUN_SECONDS,
    ]),
    ("null space (study 2): decay under the null-space damping K = k_null I", [
        ("ns decay", "1/s", metric("nullspace_decay_rate"), "{:.4f}"),
        ("ns(0)", "rad/s", metric("nullspace_qd_0"), "{:.3g}"),
        ("ns(end)", "rad/s", metric("nullspace_qd_end"), "{:.3g}"),
        ("max|dp|", "m", metric("max_ee_error"), "{:.2e}"),
    ]),
]


def format_table(runs: dict[str, Run], engine: str = "reference") -> str:
    """The planar figures of every run, as tables of at most ``WIDTH`` characters."""
    return format_runs(f"engine: {engine}", runs, GROUPS, [
        "paper: Sec. 5.3.1 (+-45 deg arc, centre and timing not given; shown beside both amplitudes;",
        "  '~' = 'of the order of'); blank: the paper gives no figure.",
        "ns decay: fitted rate of RNS-C's |(I - M_Al^+ M_Al) qd| / OS-C's |(I - J_M# J) qd|_M",
        "  (K = 1/s expected); ns(0), ns(end): Euclidean null-space norms."])


def _label(name: str) -> str:
    return {"os": "OS-C", "rns": "RNS-C"}.get(name.split("-")[1].rstrip("0123456789"), name) + (
        " + (21)" if "rns21" in name else "")


def arc_degrees(scenario) -> float:
    """The extent of a study-1 scenario's arc [deg] (its waypoints' span: 0 -> 45 -> 0 deg is 45)."""
    w = dict(zip(scenario.trajectory_names, scenario.w))
    wp = [w[k] for k in w if re.fullmatch(r"traj\.waypoint\d+", k)]
    return float(np.degrees(max(wp) - min(wp))) if wp else math.nan


def study1_title(runs: dict[str, Run], names: list[str], suffix: str) -> str:
    """"Study 1 (45 deg arc)", "Study 1-90 (90 deg arc)": which arc the figure shows."""
    deg = arc_degrees(runs[names[0]].scenario)
    return f"Study 1{suffix} ({deg:.0f} deg arc)" if math.isfinite(deg) else f"Study 1{suffix}"


def plot_study1(runs: dict[str, Run], names: list[str], out_dir: Path, suffix: str = "") -> list[Path]:
    """Figs. 4-6 for the study-1 scenarios ``names`` (those that ran)."""
    plt = pyplot()
    names = [n for n in names if n in runs and runs[n].table is not None]
    if not names:
        return []
    paths = []
    study = study1_title(runs, names, suffix)
    # Fig. 4: EE position and force (the laws' curves overlay), then their errors on a log scale (they differ)
    fig, ax = plt.subplots(5, 1, figsize=(7, 11), sharex=True)
    for n in names:
        t = runs[n].table
        ax[0].plot(t["t"], t["ee_x"], label=_label(n))
        ax[1].plot(t["t"], t["ee_z"], label=_label(n))
        ax[2].plot(t["t"], t["f_normal"], label=_label(n))
        ax[3].semilogy(*positive(t["t"], np.abs(t["x_des"] - t["x"])), label=_label(n))
        ax[4].semilogy(*positive(t["t"], np.abs(t["f_des"] - t["f_normal"])), label=_label(n))
    ax[2].plot(t["t"], t["f_des"], "k:", label="f_des")
    log_floor(ax[3]), log_floor(ax[4])
    for a, yl in zip(ax, ["EE x [m]", "EE z [m]", "normal force [N]", "|x_des - x| along the arc [m]",
                          "|f_des - f| [N]"]):
        a.set_ylabel(yl, fontsize=8), a.grid(True, which="both", alpha=0.4), a.legend(fontsize=7)
    ax[-1].set_xlabel("t [s]")
    fig.suptitle(f"{study}: end-effector position, force and their errors (cf. Fig. 4)")
    paths.append(save(fig, out_dir / f"fig4_study1{suffix}_ee.png"))
    paths.append(plot_path(runs, names, out_dir / f"fig4_study1{suffix}_path.png",
                           f"{study}: the arm along the arc, one law per panel"))
    # Fig. 5: joint velocities and torques, one y scale per row (OS-C's and RNS-C's peaks compare at a glance)
    fig, ax = plt.subplots(2, len(names), figsize=(4 * len(names), 6), sharex=True, sharey="row", squeeze=False)
    for j, n in enumerate(names):
        t = runs[n].table
        for i in range(3):
            ax[0, j].plot(t["t"], t[f"theta_dot[{i + 1}]"], label=f"qd{i + 1}")
            ax[1, j].plot(t["t"], t[f"tau[{i + 1}]"], label=f"tau{i + 1}")
        ax[0, j].plot(t["t"], t["qd_norm"], "k--", label="|qd|")
        ax[0, j].set_title(_label(n))
        ax[0, j].set_ylabel("joint velocity [rad/s]"), ax[1, j].set_ylabel("joint torque [N m]")
        ax[1, j].set_xlabel("t [s]")
        for a in ax[:, j]:
            a.grid(True), a.legend(fontsize=7)
    fig.suptitle(f"{study}: joint velocities and torques (cf. Fig. 5)")
    paths.append(save(fig, out_dir / f"fig5_study1{suffix}_joints.png"))
    # Fig. 6: condition numbers and kinetic energy
    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    for n in names:
        t = runs[n].table
        ax[0].plot(t["t"], t["cond_mobility"], label=_label(n))
        ax[1].plot(t["t"], t["cond_coupling"], label=_label(n))
        ax[2].semilogy(*positive(t["t"], t["kinetic_energy"]), label=_label(n))
    log_floor(ax[2])
    for a, yl in zip(ax, ["cond(J M^-1 J^T)", "cond(M_Al M_Al^T)", "kinetic energy [J]"]):
        a.set_ylabel(yl), a.grid(True), a.legend(fontsize=8)
    ax[-1].set_xlabel("t [s]")
    fig.suptitle(f"{study}: condition numbers and kinetic energy (cf. Fig. 6)")
    paths.append(save(fig, out_dir / f"fig6_study1{suffix}_criteria.png"))
    return paths


def _arm_points(scenario: Scenario):
    """theta -> the arm's points in its plane (base, joints, EE): a 2 x (n + 2) array, from the plant model."""
    plant = plant_system(scenario.arm)
    q = ca.SX.sym("q", plant.n)
    kin = plant.arm.kinematics(q, scenario.q[:scenario.arm_np])
    pts = ca.horzcat(ca.DM.zeros(3), *kin.p, kin.p_ee)[plant.plane, :]
    f = ca.Function("arm_points", [q], [pts])
    return lambda theta: np.array(f(theta))


def plot_path(runs: dict[str, Run], names: list[str], path: Path, title: str, snapshots: int = 7) -> Path:
    """The EE path over the surface with arm snapshots (darker = later) at ``snapshots`` instants evenly spread over
    the run (named in the title), one panel per run."""
    plt = pyplot()
    fig, ax = plt.subplots(1, len(names), figsize=(4.2 * len(names), 5.2), squeeze=False)
    instants = None
    for j, n in enumerate(names):
        run, a = runs[n], ax[0, j]
        t, s = run.table, run.scenario
        v = dict(zip(s.plant_names, s.q))
        ax_names = [k for k in s.plant_names if k.startswith("surface.centre_")]
        cx, cz, r = v[ax_names[0]], v[ax_names[1]], v["surface.radius"]
        phi = np.linspace(-np.pi, np.pi, 721)
        a.plot(cx + r * np.cos(phi), cz + r * np.sin(phi), color="0.6", lw=3, alpha=0.5, label="surface")
        points = _arm_points(s)
        n_joints = len(s.theta0)
        idx = np.linspace(0, len(t["t"]) - 1, snapshots).astype(int)
        instants = instants if instants is not None else [float(t["t"][k]) for k in idx]
        seen = [np.array([t["ee_x"], t["ee_z"]])]
        for i, k in enumerate(idx):
            pts = points([t[f"theta[{m + 1}]"][k] for m in range(n_joints)])
            seen.append(pts)
            shade = 0.75 - 0.7 * i / max(snapshots - 1, 1)
            a.plot(pts[0], pts[1], "-o", color=str(shade), ms=3, lw=1.5,
                   label="arm (light to dark: earlier to later)" if i == 0 else None)
        a.plot(t["ee_x"], t["ee_z"], "r", lw=1.2, label="EE path")
        a.set_title(_label(n), fontsize=10), a.set_aspect("equal"), a.grid(True, alpha=0.4)
        a.set_xlabel("world x [m]")
        every = np.hstack(seen)
        lo, hi = every.min(axis=1) - 0.15, every.max(axis=1) + 0.15
        a.set_xlim(lo[0], hi[0]), a.set_ylim(lo[1], hi[1])
    ax[0, 0].set_ylabel("world z [m]"), ax[0, 0].legend(fontsize=7, loc="upper left")
    when = ", ".join(f"{x:.3g}" for x in instants) if instants else ""
    fig.suptitle(f"{title}\narm drawn at t = {when} s" if when else title)
    return save(fig, path)


def plot_study2(runs: dict[str, Run], names: list[str], out_dir: Path) -> list[Path]:
    """Figs. 7-8 for the study-2 scenarios."""
    plt = pyplot()
    names = [n for n in names if n in runs and runs[n].table is not None]
    if not names:
        return []
    paths = []
    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    for n in names:
        t = runs[n].table
        ax[0].plot(t["t"], t["ee_x"] - t["ee_x"][0], label=_label(n))
        ax[1].plot(t["t"], t["ee_z"] - t["ee_z"][0], label=_label(n))
        ax[2].plot(t["t"], t["f_des"] - t["f_normal"], label=_label(n))
    for a, yl in zip(ax, ["EE x error [m]", "EE z error [m]", "force error [N]"]):
        a.set_ylabel(yl), a.grid(True), a.legend(fontsize=8)
    ax[-1].set_xlabel("t [s]")
    fig.suptitle("Study 2: position and force errors with null-space damping (cf. Fig. 7)")
    paths.append(save(fig, out_dir / "fig7_study2_errors.png"))
    fig, ax = plt.subplots(2, len(names), figsize=(4 * len(names), 6), sharex=True, squeeze=False)
    for j, n in enumerate(names):
        t = runs[n].table
        for i in range(3):
            ax[0, j].plot(t["t"], t[f"theta_dot[{i + 1}]"], label=f"qd{i + 1}")
        ax[0, j].set_title(_label(n)), ax[0, j].set_ylabel("joint velocity [rad/s]")
        ax[1, j].semilogy(t["t"], t["nullspace_J"], label="|(I-J+J) qd|")
        ax[1, j].semilogy(t["t"], t["nullspace_MAl"], "--", label="|(I-MAl+MAl) qd|")
        ax[1, j].semilogy(t["t"], t["nullspace_JM"], ":", label="|(I-J_M#J) qd|_M [(kg m2)^1/2 rad/s]")
        ax[1, j].semilogy(t["t"], t["nullspace_MAl"][0] * np.exp(-t["t"]), "k", lw=0.5, label="exp(-t)")
        ax[1, j].set_ylabel("null-space velocity [rad/s]"), ax[1, j].set_xlabel("t [s]")
        for a in ax[:, j]:
            a.grid(True), a.legend(fontsize=7)
    fig.suptitle("Study 2: joint velocities with null-space damping (cf. Fig. 8)")
    paths.append(save(fig, out_dir / "fig8_study2_joints.png"))
    return paths


def plot_all(runs: dict[str, Run], out_dir) -> list[Path]:
    out_dir = Path(out_dir)
    paths = plot_study1(runs, ["study1-os", "study1-rns", "study1-rns21"], out_dir)
    paths += plot_study1(runs, ["study1-os-90", "study1-rns-90", "study1-rns21-90"], out_dir, suffix="-90")
    paths += plot_study2(runs, ["study2-os", "study2-rns"], out_dir)
    return paths
