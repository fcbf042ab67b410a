"""The spatial study's report (docs/spatial-study.md): its tables, its plots and the m0 sweep of RNS-C + (21).

Input everywhere: ``runs``, a dict run name -> :class:`rnsfmu.report.Run` (the same record the planar report
uses: the resolved scenario, the recorded table or None if the run failed, its figures from
``rnsfmu.families.spatial.study.compute_metrics``, an error message, seconds).

* ``format_spatial_table(runs, engine)``: the figures of the design page's Sec. 6, one row per run, in tables
  of at most 100 columns (tracking, limits, self-motion);
* ``plot_spatial(runs, out_dir)``: PNGs of the TCP path on the table, the normal force, |theta_dot|, the
  self-motion drift |theta - theta0| and torque / joint velocity relative to the URDF limits; one set per
  sampling period (``spatial_*.png`` at 1 ms, ``spatial_*-0.1ms.png`` at 0.1 ms ...);
* ``spatial_scenario(name, overrides, period)``: a scenario at another sampling period, named ``NAME-0.1ms``;
* ``m0_sweep(masses, ...)``: the controller's base mass m0 (``model.base.mass``; the plant unchanged) swept for
  panda-rns21, ``format_m0_table`` and ``plot_m0`` its table (joint displacement per closed circle) and PNG.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import casadi as ca
import numpy as np

from ...controller.path import build_path, segment_ends
from ...plant.recursive import rns_terms
from ...report import FORCE_AFTER_1S, MAX_KE, PEAK_QD, RUN_SECONDS, Run, format_runs, metric, pyplot, save, tables
from ...runs import execute
from ...scenarios import load_scenario
from .scenarios import table_plant, task_controller

M0_DEFAULT = (10.0, 100.0, 1.0e3, 1.0e4)
M0_SCENARIO = "panda-rns21"

# What the design page's Sec. 8 quotes from an independent reference run (for the footnotes / docs).
REFERENCE = {
    "panda-rns21": {"qd_norm_1": 0.027},
    "panda-rns21-0.1ms": {"qd_norm_1": 0.0026},
}
FELL = 5.0                            # rad: a drift plot puts runs beyond this in a panel of their own
IDEAL_CIRCLE_DRIFT = 0.146            # rad: one circle under ideal resolution (M_Al^+ 0.1458, J^+ 0.1463)


# ------------------------------------------------------------------ figures taken from a run

def _segments(s):
    """[(start, end)] of the moving (arc/line) segments of the scenario's path that lie within the run."""
    names = list(s.trajectory_names)
    ends = segment_ends(s.w, s.n_segments)
    t0 = float(s.w[names.index("path.t_start")])
    starts = np.concatenate([[t0], ends[:-1]])
    kinds = [s.w[names.index(f"seg{i}.kind")] for i in range(1, s.n_segments + 1)]
    return [(float(a), float(b)) for a, b, k in zip(starts, ends, kinds)
            if k > 0 and b > a and b <= s.stop_time + 1e-9]


def _row_at(table, t_query: float) -> int:
    return int(np.argmin(np.abs(table["t"] - t_query)))


def circle_drifts(run: Run) -> list[float]:
    """|theta(end_k) - theta(start_k)| [rad] of every moving segment k (a closed circle): how far one closed
    path leaves the joints (the design page's 0.146 rad under ideal resolution)."""
    if run.table is None:
        return []
    th = run.table.group("theta")
    t_end = run.table["t"][-1]
    out = []
    for a, b in _segments(run.scenario):
        if b > t_end + 1e-9:
            break
        out.append(float(np.linalg.norm(th[_row_at(run.table, b)] - th[_row_at(run.table, a)])))
    return out


def _limits(s):
    desc = table_plant(s.arm).desc
    return (np.array([j.effort for j in desc.joints]), np.array([j.velocity for j in desc.joints]))


def _drift(run: Run) -> np.ndarray:
    return np.linalg.norm(run.table.group("theta") - np.asarray(run.scenario.theta0), axis=1)


def sampling_suffix(period: float) -> str:
    """'' at the scenarios' 1 ms, '-0.1ms' at 1e-4 s, ..."""
    return "" if math.isclose(period, 1e-3, rel_tol=1e-9) else f"-{period * 1e3:g}ms"


def spatial_scenario(name: str, overrides: dict | None = None, period: float | None = None, rename: str | None = None):
    """``load_scenario(name, **overrides)``; with ``period`` at that sampling period (the substep kept) and
    named NAME-<period>ms unless it is 1 ms; ``rename`` names it outright."""
    ov = dict(overrides or {})
    if period is not None:
        ov["sampling_period"] = float(period)
    s = load_scenario(name, **ov)
    new = rename or (name + sampling_suffix(period) if period is not None else None)
    return dataclasses.replace(s, name=new) if new and new != s.name else s


# ------------------------------------------------------------------ tables

def _circle(k):
    def get(run):
        d = circle_drifts(run)
        return d[k - 1] if len(d) >= k else None
    return get


# groups of (header, unit, getter(run), format); each group starts a table, split further to fit WIDTH
GROUPS = [
    ("tracking (design Sec. 6)", [
        ("max|dp|", "m", metric("max_position_error"), "{:.2e}"),
        ("max|dR|", "rad", metric("max_orientation_error"), "{:.2e}"),
        FORCE_AFTER_1S,
        ("cond(Jv)", "", metric("max_cond_position"), "{:.3g}"),
        ("finite", "", lambda r: None if "finite" not in r.metrics else ("yes" if r.metrics["finite"] else "NO"),
         "{}"),
        ("Ts", "ms", lambda r: r.scenario.sampling_period * 1e3, "{:g}"),
        RUN_SECONDS,
    ]),
    ("effort and limits", [
        PEAK_QD,
        ("t_peak", "s", metric("peak_qd_time"), "{:.2f}"),
        MAX_KE,
        ("tau/lim", "", metric("max_tau_ratio"), "{:.3f}"),
        ("qd/lim", "", metric("max_qd_ratio"), "{:.3f}"),
        ("range+", "rad", metric("max_range_excess"), "{:.3g}"),
    ]),
    ("self-motion: |qd| and drift |theta - theta0| 0.25 s after each circle k, drift at the end", [
        ("|qd|1", "rad/s", metric("qd_norm_1"), "{:.3g}"),
        ("|qd|2", "rad/s", metric("qd_norm_2"), "{:.3g}"),
        ("|qd|3", "rad/s", metric("qd_norm_3"), "{:.3g}"),
        ("drift1", "rad", metric("drift_1"), "{:.4f}"),
        ("drift2", "rad", metric("drift_2"), "{:.4f}"),
        ("drift3", "rad", metric("drift_3"), "{:.4f}"),
        ("end", "rad", metric("final_drift"), "{:.4f}"),
    ]),
    ("closed circles: joint gap |theta(end) - theta(start)| of circle k; kinetic energy 0.25 s after it", [
        ("circ1", "rad", _circle(1), "{:.4f}"),
        ("circ2", "rad", _circle(2), "{:.4f}"),
        ("circ3", "rad", _circle(3), "{:.4f}"),
        ("KE1", "J", metric("kinetic_energy_1"), "{:.2g}"),
        ("KE2", "J", metric("kinetic_energy_2"), "{:.2g}"),
        ("KE3", "J", metric("kinetic_energy_3"), "{:.2g}"),
    ]),
]


def format_spatial_table(runs: dict[str, Run], engine: str = "reference") -> str:
    """The spatial figures of every run, as tables of at most ``WIDTH`` characters."""
    return format_runs(f"spatial study, engine: {engine}", runs, GROUPS, [
        "max|dp|: TCP error in the table plane; cond(Jv): max cond of the 3x3 translational block",
        "  of J M^-1 J^T; tau/lim, qd/lim: max_i |tau_i|/tau_lim_i, |qd_i|/qd_lim_i (URDF limits);",
        "  range+: how far a joint leaves its URDF range; circ k: |theta(end) - theta(start)| of circle k.",
        "an independent reference run: panda-rns21 |qd|1 = 0.027 rad/s at 1 ms, 0.0026 at",
        "  0.1 ms; ideal resolution leaves 0.146 rad per circle."])


# ------------------------------------------------------------------ plots

def _label(name: str) -> str:
    base = name.split("-0.")[0]
    lab = {"panda-os": "OS-C", "panda-os-taskgravity": "OS-C, task-space gravity", "panda-os-posture":
           "OS-C + posture", "panda-rns": "RNS-C", "panda-rns21": "RNS-C + (21)", "panda-rns23": "RNS-C + (23)"}
    return lab.get(base, name)


def _mark_cycles(ax, s, label=True):
    for i, (a, b) in enumerate(_segments(s)):
        ax.axvspan(a, b, color="0.92", zorder=0, label="circle" if (label and i == 0) else None)
        ax.axvline(b + 0.25, color="k", ls=":", lw=0.8, zorder=0,
                   label="0.25 s after a circle" if (label and i == 0) else None)


def _by_sampling(runs: dict[str, Run]) -> dict[float, dict[str, Run]]:
    groups: dict[float, dict[str, Run]] = {}
    for n, r in runs.items():
        if r.table is not None and len(r.table) > 1:
            groups.setdefault(float(r.scenario.sampling_period), {})[n] = r
    return groups


def plot_spatial(runs: dict[str, Run], out_dir) -> list[Path]:
    """The study's PNGs, one set per sampling period (file names: ``spatial_<what><suffix>.png``)."""
    out_dir = Path(out_dir)
    paths = []
    for period, group in sorted(_by_sampling(runs).items(), reverse=True):
        paths += _plot_group(group, out_dir, sampling_suffix(period), period)
    return paths


def _plot_group(runs: dict[str, Run], out_dir: Path, sfx: str, period: float) -> list[Path]:
    plt = pyplot()
    names = list(runs)
    first = runs[names[0]]
    s0 = first.scenario
    tag = f" (sampling {period * 1e3:g} ms)"
    paths = []

    # 1. the TCP path on the table, with the desired circle, and the in-plane error over time
    fig, ax = plt.subplots(1, 2, figsize=(12, 5))
    t0 = first.table
    ax[0].plot(t0["p_des_x"], t0["p_des_y"], "k", lw=3, alpha=0.25, label="desired circle")
    for n in names:
        t = runs[n].table
        ax[0].plot(t["ee_x"], t["ee_y"], lw=1, label=_label(n))
        ax[1].semilogy(t["t"], np.maximum(t["position_error"], 1e-12), lw=0.8, label=_label(n))
    ax[0].plot(t0["ee_x"][0], t0["ee_y"][0], "ko", label="start")
    ax[0].set_aspect("equal", adjustable="datalim")
    ax[0].set_xlabel("TCP x [m]"), ax[0].set_ylabel("TCP y [m]"), ax[0].set_title("TCP path on the table (x-y)")
    ax[1].set_xlabel("t [s]"), ax[1].set_ylabel("in-plane TCP error [m]"), ax[1].set_title("tracking error")
    _mark_cycles(ax[1], s0, label=False)
    for a in ax:
        a.grid(True), a.legend(fontsize=7)
    fig.suptitle("Panda wiping: TCP path" + tag)
    paths.append(save(fig, out_dir / f"spatial_path{sfx}.png"))

    # 2. the normal force
    fig, ax = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for n in names:
        t = runs[n].table
        ax[0].plot(t["t"], t["f_normal"], lw=1, label=_label(n))
        ax[1].semilogy(t["t"], np.maximum(np.abs(t["f_des"] - t["f_normal"]), 1e-12), lw=0.8, label=_label(n))
    ax[0].plot(t0["t"], t0["f_des"], "k:", label="f_des")
    ax[0].set_ylabel("normal force [N]"), ax[1].set_ylabel("|f - f_des| [N]"), ax[1].set_xlabel("t [s]")
    for a in ax:
        _mark_cycles(a, s0, label=False)
        a.grid(True), a.legend(fontsize=7)
    fig.suptitle("Panda wiping: normal force" + tag)
    paths.append(save(fig, out_dir / f"spatial_force{sfx}.png"))

    # 3. |theta_dot| (log)
    fig, ax = plt.subplots(figsize=(9, 5))
    for n in names:
        t = runs[n].table
        ax.semilogy(t["t"], np.maximum(t["qd_norm"], 1e-9), lw=1, label=_label(n))
    _mark_cycles(ax, s0)
    ax.set_xlabel("t [s]"), ax.set_ylabel("|theta_dot| [rad/s]"), ax.grid(True, which="both", alpha=0.4)
    ax.legend(fontsize=7)
    ax.set_title("Joint speed |theta_dot|: what remains in the pauses is self-motion" + tag)
    paths.append(save(fig, out_dir / f"spatial_qd{sfx}.png"))

    # 4. self-motion drift |theta - theta0| (a run that falls along its self-motion gets a panel of its own)
    fell = [n for n in names if np.nanmax(_drift(runs[n])) > FELL]
    kept = [n for n in names if n not in fell]
    fig, axes = plt.subplots(2 if fell and kept else 1, 1, figsize=(9, 8 if fell and kept else 5), sharex=True,
                             squeeze=False)
    for ax, sel in zip(axes[:, 0], [g for g in (kept, fell) if g]):
        for n in sel:
            r = runs[n]
            ax.plot(r.table["t"], _drift(r), lw=1, color=f"C{names.index(n)}", label=_label(n))
        _mark_cycles(ax, s0)
        ax.axhline(IDEAL_CIRCLE_DRIFT, color="r", ls="--", lw=0.6, label="ideal resolution, one circle (0.146 rad)")
        ax.set_ylabel("|theta - theta0| [rad]"), ax.grid(True), ax.legend(fontsize=7)
        if sel is fell:
            ax.set_title(f"runs that leave theta0 by more than {FELL:g} rad", fontsize=9)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Self-motion drift |theta - theta0|" + tag)
    paths.append(save(fig, out_dir / f"spatial_drift{sfx}.png"))

    # 5. torque and joint velocity relative to the URDF limits
    fig, ax = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for n in names:
        r = runs[n]
        tau_lim, qd_lim = _limits(r.scenario)
        ax[0].semilogy(r.table["t"], np.maximum(np.max(np.abs(r.table.group("tau_cmd")) / tau_lim, axis=1), 1e-6),
                       lw=0.8, label=_label(n))
        ax[1].semilogy(r.table["t"], np.maximum(np.max(np.abs(r.table.group("theta_dot")) / qd_lim, axis=1), 1e-6), lw=0.8,
                   label=_label(n))
    for a, yl in zip(ax, ["max_i |tau_i| / tau_lim_i", "max_i |qd_i| / qd_lim_i"]):
        a.axhline(1.0, color="r", lw=0.8)
        _mark_cycles(a, s0, label=False)
        a.set_ylabel(yl), a.grid(True, which="both", alpha=0.4), a.legend(fontsize=7)
        a.set_ylim(bottom=1e-3)
    ax[-1].set_xlabel("t [s]")
    fig.suptitle("Torque and joint velocity relative to the URDF limits (red: the limit)" + tag)
    paths.append(save(fig, out_dir / f"spatial_limits{sfx}.png"))
    return paths


# ------------------------------------------------------------------ the m0 sweep

def m0_name(base: str, m0: float, period: float) -> str:
    return f"{base}-m0={m0:g}{sampling_suffix(period)}"


def m0_scenarios(masses=M0_DEFAULT, sampling_periods=(1e-3,), base: str = M0_SCENARIO, overrides=None) -> dict:
    """name -> the scenario ``base`` with the controller's base mass ``model.base.mass`` = m0 (the plant
    unchanged), for every m0 and sampling period; resolved (all errors before any run)."""
    out = {}
    for period in sampling_periods:
        for m0 in masses:
            ov = dict(overrides or {})
            ov["model.base.mass"] = float(m0)
            name = m0_name(base, m0, period)
            out[name] = spatial_scenario(base, ov, period, rename=name)
    return out


def m0_sweep(masses=M0_DEFAULT, engine: str = "fmpy", out_dir="results", sampling_periods=(1e-3,),
             base: str = M0_SCENARIO, overrides=None, progress: bool = False, write: bool = True) -> dict[str, Run]:
    """Run :func:`m0_scenarios` on ``engine`` (``rnsfmu.runs.execute``); name -> Run."""
    runs = {}
    for name, sc in m0_scenarios(masses, sampling_periods, base, overrides).items():
        table, metrics, error, seconds = execute(sc, engine, Path(out_dir), progress=progress, write=write)
        runs[name] = Run(sc, None if error else table, metrics, error, seconds)
    return runs


def _m0(run: Run) -> float:
    names = [p.name for p in table_plant(run.scenario.arm).arm.layout.parameters]
    return float(run.scenario.p[names.index("base.mass")])


M0_GROUPS = [
    ("m0 sweep of the controller's model (plant unchanged): joint gap of each closed circle", [
        ("m0", "kg", _m0, "{:g}"),
        ("Ts", "ms", lambda r: r.scenario.sampling_period * 1e3, "{:g}"),
        ("circ1", "rad", _circle(1), "{:.4f}"),
        ("circ2", "rad", _circle(2), "{:.4f}"),
        ("circ3", "rad", _circle(3), "{:.4f}"),
        ("end", "rad", metric("final_drift"), "{:.4f}"),
        ("ideal1", "rad", lambda r: _ideal(r.scenario), "{:.4f}"),
        ("|qd|1", "rad/s", metric("qd_norm_1"), "{:.3g}"),
        ("max|dp|", "m", metric("max_position_error"), "{:.1e}"),
    ]),
]


_IDEAL: dict = {}


def _ideal(s):
    """ideal_circle_drift(s) (M_Al^+ resolution, circle 1), computed once per model, path and start."""
    key = (s.arm, tuple(np.asarray(s.p)), tuple(np.asarray(s.w)), tuple(np.asarray(s.theta0)))
    if key not in _IDEAL:
        try:
            _IDEAL[key] = ideal_circle_drift(s)
        except ValueError:                       # no whole circle within the run
            _IDEAL[key] = None
    return _IDEAL[key]


def format_m0_table(runs: dict[str, Run], engine: str = "reference") -> str:
    out = [f"engine: {engine}"] + tables(runs, M0_GROUPS)
    notes = [f"  {name}: {run.error}" for name, run in runs.items() if run.error]
    if notes:
        out += ["failed runs:"] + notes
    out += ["circ k: |theta(end) - theta(start)| of circle k; end: |theta(stop) - theta0|; ideal1: circle 1",
            "  under ideal resolution with this m0 (theta_dot in range(M_Al^T), perfect tracking, no sampling:",
            "  ideal_circle_drift); an independent reference run: 0.146 rad at m0 = 1e4."]
    return "\n".join(out)


def plot_m0(runs: dict[str, Run], out_dir) -> list[Path]:
    """``m0_sweep.png``: the joint gap per circle against m0 (one line per circle and sampling period) and
    |theta - theta0| over time for every m0."""
    runs = {n: r for n, r in runs.items() if r.table is not None and len(r.table) > 1}
    if not runs:
        return []
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(13, 5))
    periods = sorted({r.scenario.sampling_period for r in runs.values()}, reverse=True)
    styles = ["-", "--", ":", "-."]
    for pi, period in enumerate(periods):
        sel = sorted((r for r in runs.values() if r.scenario.sampling_period == period), key=_m0)
        m0s = [_m0(r) for r in sel]
        drifts = [circle_drifts(r) for r in sel]
        for k in range(max(len(d) for d in drifts)):
            ax[0].semilogx(m0s, [d[k] if len(d) > k else np.nan for d in drifts], styles[pi % 4], marker="o",
                           color=f"C{k}", label=f"circle {k + 1}, {period * 1e3:g} ms")
        for r in sel:
            ax[1].plot(r.table["t"], _drift(r), styles[pi % 4], lw=1,
                       label=f"m0 = {_m0(r):g} kg, {period * 1e3:g} ms")
    ax[0].axhline(IDEAL_CIRCLE_DRIFT, color="r", lw=0.6, ls="--", label="ideal resolution (0.146 rad)")
    ax[0].set_xlabel("controller's base mass m0 [kg]"), ax[0].set_ylabel("|theta(end) - theta(start)| of a circle [rad]")
    ax[0].set_title("Joint gap of each closed circle")
    _mark_cycles(ax[1], next(iter(runs.values())).scenario, label=False)
    ax[1].set_xlabel("t [s]"), ax[1].set_ylabel("|theta - theta0| [rad]"), ax[1].set_title("Self-motion drift")
    for a in ax:
        a.grid(True, which="both", alpha=0.4), a.legend(fontsize=7)
    base = _label(next(iter(runs)).split("-m0=")[0])
    fig.suptitle(f"{base}: sweep of the controller's base mass m0 (plant unchanged)")
    return [save(fig, Path(out_dir) / "m0_sweep.png")]


# ------------------------------------------------------------------ ideal resolution (a check of the runs)

RESOLUTIONS = ("M_Al", "J", "J_M")


def _resolution_function(arm: str, resolution: str):
    """(theta, p) -> (B, J6, p_ee, R_ee): theta_dot = B (J6 B)^-1 V is the resolution whose joint velocity lies
    in range(B): B = M_Al^T (RNS-C with no null-space velocity, RNS-C + (21) ideally), J6^T (the pseudoinverse),
    M^-1 J6^T (the dynamically consistent inverse: OS-C from rest with no null-space torque, ideally)."""
    rec = task_controller(arm, "rns").law.rec
    n = rec.n
    th, p = ca.SX.sym("theta", n), ca.SX.sym("p", rec.np)
    pose = rec.pose(th, rec.unpack(p))
    J = rec.jacobian(pose)
    if resolution == "M_Al":
        B = rns_terms(rec, th, ca.SX.zeros(n), p)["M_Al"].T
    elif resolution == "J":
        B = J.T
    elif resolution == "J_M":
        M, _, _ = rec.crba(th, rec.unpack(p), pose)
        B = ca.solve(M, J.T)
    else:
        raise ValueError(f"resolution must be one of {RESOLUTIONS}, got {resolution!r}")
    return ca.Function("resolution", [th, p], [B, J, pose.p_ee, pose.R_ee])


def ideal_circle_drift(s, resolution: str = "M_Al", h: float = 4e-3, circle: int = 1) -> float:
    """|theta(end) - theta(start)| [rad] of circle ``circle`` of scenario ``s`` under ideal velocity resolution
    (perfect tracking, no sampling): theta_dot = B (J B)^-1 V, V = [v_des + 10 (p_des - p); -10 e_R] (the small
    correction only keeps the integration on the path), RK4 with step ``h``, from theta0 at the start of circle 1
    (the circles before ``circle`` integrated too); B of ``_resolution_function`` with the controller's model s.p."""
    fn = _resolution_function(s.arm, resolution)
    path = build_path(s.n_segments)
    p = np.asarray(s.p, dtype=float)
    theta = np.array(s.theta0, dtype=float)
    R0 = np.array(fn(theta, p)[3])
    segs = _segments(s)
    if len(segs) < circle:
        raise ValueError(f"scenario {s.name!r} has {len(segs)} circles within its run")

    def qdot(t, q):
        B, J, pe, R = (np.array(v) for v in fn(q, p))
        ref = path(t, np.asarray(s.w))
        p_des, v_des = np.array(ref[0]).ravel(), np.array(ref[1]).ravel()
        E = R @ R0.T
        e_R = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
        V = np.concatenate([v_des + 10.0 * (p_des - pe.ravel()), -10.0 * e_R])
        return B @ np.linalg.solve(J @ B, V)

    start = None
    for k, (a, b) in enumerate(segs[:circle], start=1):
        steps = max(1, int(round((b - a) / h)))
        dt = (b - a) / steps
        if k == circle:
            start = theta.copy()
        for i in range(steps):
            t = a + i * dt
            k1 = qdot(t, theta)
            k2 = qdot(t + dt / 2, theta + dt / 2 * k1)
            k3 = qdot(t + dt / 2, theta + dt / 2 * k2)
            k4 = qdot(t + dt, theta + dt * k3)
            theta = theta + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return float(np.linalg.norm(theta - start))
