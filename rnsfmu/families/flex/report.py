"""The flexible-base study's table and plots (issue 13; ``rnsfmu report --flex``; docs/flexible-base.md).

Input: ``runs``, scenario name -> ``report.Run`` of the flex scenarios. Tables (at most ``report.WIDTH``
columns, ``report.tables``): world-frame tracking and force; joint space and torques; base vibration.
Plots (``flex_*.png``): world tangential error and force error; |theta_dot|; the base's displacement about its
quasi-static deflection and its vibration energy (log scale); beside them ``flex_table.md``, the main figures as
one markdown table.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...report import (COND_COUPLING, FORCE_AFTER_1S, HALF_CYCLE_QD, MAX_TAU, PEAK_QD, RUN_SECONDS, T_PEAK, Run,
                       format_runs, metric, pyplot, save)
from .study import fixed_base_gap, vibration, world_task

FLEX_GROUPS = [
    ("flexible base: world-frame tracking and force", [
        ("max|dx|w", "m", metric("max_world_tangential_error"), "{:.2e}"),
        ("max|dx|c", "m", metric("max_tangential_error"), "{:.2e}"),
        ("fixed|dx|", "m", metric("fixed_base_tangential_error"), "{:.2e}"),
        ("gap dx", "m", metric("world_gap_to_fixed"), "{:.2e}"),
        ("gap f", "N", metric("force_gap_to_fixed"), "{:.2e}"),
        FORCE_AFTER_1S,
        MAX_TAU,
        RUN_SECONDS,
    ]),
    ("flexible base: joint space", [
        PEAK_QD,
        T_PEAK,
        HALF_CYCLE_QD,
        ("resid|qd|", "rad/s", metric("residual_qd_norm"), "{:.3g}"),
        COND_COUPLING,
    ]),
    ("flexible base: base vibration (about the quasi-static deflection F_E / K_b)", [
        ("peak|pB|", "m", metric("peak_base_displacement"), "{:.3g}"),
        ("peak vib", "m", metric("peak_base_vibration"), "{:.3g}"),
        ("Evib(T/2)", "J", metric("vibration_energy_half_cycle"), "{:.3g}"),
        ("Evib(6s)", "J", metric("vibration_energy_end_of_motion"), "{:.3g}"),
        ("Evib(end)", "J", metric("vibration_energy_final"), "{:.3g}"),
        ("decay", "1/s", metric("vibration_decay_rate"), "{:.3g}"),
    ]),
]

NOTES = ["max|dx|w: tangential error of the EE in the world frame (the plant's EE); fixed|dx|: the same law's",
         "  on the fixed base (study.fixed_base_scenario, reference simulation); gap dx, gap f: max over",
         "  the run of |e_flex(t) - e_fixed(t)|, |f_flex(t) - f_fixed(t)| (0: tracks as if the base were",
         "  fixed); max|dx|c: the controller's own view of the tangential error (the fixed-base model misses",
         "  the base);",
         "peak vib: max |p_B - F_E / K_b|; Evib = 1/2 m_b |V_B|^2 + 1/2 K_b |p_B - F_E / K_b|^2, at T/2 (the",
         "  pause), at the end of the motion (6 s) and of the run (9 s); decay: fitted rate of Evib after the",
         "  motion (the base alone, 2 D_b / (m_b + arm) ~ 0.8 1/s)."]


def add_fixed_base_gaps(runs: dict[str, Run]) -> None:
    """Put ``study.fixed_base_gap``'s figures into each successful run's metrics."""
    for run in runs.values():
        if run.table is not None and not run.error:
            run.metrics.update(fixed_base_gap(run.table, run.scenario))


def format_flex_table(runs: dict[str, Run], engine: str = "reference") -> str:
    add_fixed_base_gaps(runs)
    return format_runs(f"engine: {engine}", runs, FLEX_GROUPS, NOTES)


def markdown_table(runs: dict[str, Run]) -> str:
    """One markdown table of the main figures (for docs/flexible-base.md)."""
    cols = [("max world tang. error m", "max_world_tangential_error", "{:.1e}"),
            ("gap to fixed base m", "world_gap_to_fixed", "{:.1e}"),
            ("force error after 1 s N", "max_force_error_after_1s", "{:.1e}"),
            ("peak \\|qd\\| rad/s", "peak_qd_norm", "{:.3g}"),
            ("residual \\|qd\\| rad/s", "residual_qd_norm", "{:.3g}"),
            ("max \\|tau\\| N m", "max_abs_tau", "{:.3g}"),
            ("peak \\|p_B\\| mm", "peak_base_displacement", "{:.3g}"),
            ("peak vibration mm", "peak_base_vibration", "{:.3g}"),
            ("E_vib at T/2 J", "vibration_energy_half_cycle", "{:.2e}"),
            ("E_vib at 6 s J", "vibration_energy_end_of_motion", "{:.2e}"),
            ("E_vib at 9 s J", "vibration_energy_final", "{:.2e}"),
            ("decay 1/s", "vibration_decay_rate", "{:.3g}")]
    lines = ["| scenario | " + " | ".join(c[0] for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for name, run in runs.items():
        vals = []
        for _, key, fmt in cols:
            v = run.metrics.get(key)
            if v is not None and key in ("peak_base_displacement", "peak_base_vibration"):
                v = 1e3 * v
            vals.append("FAILED" if v is None else fmt.format(v))
        lines.append(f"| {name} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def plot_flex(runs: dict[str, Run], out_dir) -> list[Path]:
    plt = pyplot()
    out_dir = Path(out_dir)
    ok = {n: r for n, r in runs.items() if r.table is not None}
    if not ok:
        return []
    paths = []
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for n, r in ok.items():
        t = r.table["t"]
        xw, _ = world_task(r.table, r.scenario)
        ax[0].plot(t, 1e3 * (r.table["x_des"] - xw), label=n)
        ax[1].plot(t, r.table["f_des"] - r.table["f_normal"], label=n)
    ax[0].set_ylabel("x_des - x (world) [mm]")
    ax[1].set_ylabel("f_des - f [N]")
    ax[1].set_xlabel("t [s]")
    ax[0].legend(fontsize=7)
    ax[0].set_title("flexible base: EE tracking and force errors in the world frame")
    paths.append(save(fig, out_dir / "flex_tracking.png"))
    fig, ax = plt.subplots(figsize=(8, 4))
    for n, r in ok.items():
        ax.plot(r.table["t"], r.table["qd_norm"], label=n)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|theta_dot| [rad/s]")
    ax.set_title("flexible base: joint velocity")
    ax.legend(fontsize=7)
    paths.append(save(fig, out_dir / "flex_qd.png"))
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for n, r in ok.items():
        dev, E = vibration(r.table, r.scenario)
        ax[0].plot(r.table["t"], 1e3 * dev, label=n)
        ax[1].semilogy(r.table["t"], np.maximum(E, 1e-14), label=n)
    ax[0].set_ylabel("|p_B - F_E/K_b| [mm]")
    ax[1].set_ylabel("E_vib [J]")
    ax[1].set_xlabel("t [s]")
    ax[0].legend(fontsize=7)
    ax[0].set_title("flexible base: base vibration about its quasi-static deflection")
    paths.append(save(fig, out_dir / "flex_vibration.png"))
    md = out_dir / "flex_table.md"
    md.write_text(markdown_table(runs) + "\n")
    paths.append(md)
    return paths
