"""The comparison table (ours beside the paper's figures) and the plots like the paper's Figs. 4-8.

Input everywhere: ``runs``, a dict scenario name -> ``Run`` (the resolved scenario, the
recorded table or None if the run failed, its metrics, an error message).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .metrics import Table
from .scenarios import Scenario


WIDTH = 100                           # characters a printed table may take




def metric(key):
    return lambda run: run.metrics.get(key)


def _seconds(run):
    return run.seconds if math.isfinite(run.seconds) else None


# columns (header, unit, getter(run) -> value or None, format) of more than one study's tables
PEAK_QD = ("peak|qd|", "rad/s", metric("peak_qd_norm"), "{:.4g}")
T_PEAK = ("t_peak", "s", metric("peak_qd_time"), "{:.3f}")
HALF_CYCLE_QD = ("|qd|(T/2)", "rad/s", metric("half_cycle_qd_norm"), "{:.3g}")
MAX_KE = ("maxKE", "J", metric("max_kinetic_energy"), "{:.3g}")
COND_COUPLING = ("cond(MAlMAlT)", "", metric("max_cond_coupling"), "{:.3g}")
MAX_TAU = ("max|tau|", "N.m", metric("max_abs_tau"), "{:.3g}")
FORCE_AFTER_1S = ("|df|>1s", "N", metric("max_force_error_after_1s"), "{:.2e}")
RUN_SECONDS = ("run s", "s", _seconds, "{:.1f}")



@dataclass
class Run:
    scenario: Scenario
    table: Table | None
    metrics: dict = field(default_factory=dict)
    error: str = ""
    seconds: float = math.nan




def format_value(fmt, v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return fmt.format(v)


def _render(title: str, rows: list[list[str]], head: list[str], units: list[str]) -> list[str]:
    widths = [max(len(r[i]) for r in [head, units] + rows) for i in range(len(head))]

    def line(r):
        return "  ".join(v.rjust(w) if i else v.ljust(w) for i, (v, w) in enumerate(zip(r, widths)))
    return [title, line(head), line(units), line(["-" * w for w in widths])] + [line(r) for r in rows]


def tables(runs: dict[str, Run], groups, width: int = WIDTH) -> list[str]:
    names = list(runs)
    name_w = max([len("scenario")] + [len(n) for n in names])
    out = []
    for title, cols in groups:
        cells = []
        for head, unit, get, fmt in cols:
            vals = []
            for n in names:
                r = runs[n]
                vals.append("FAILED" if r.error and not r.metrics else format_value(fmt, get(r)))
            if any(vals):                                 # a figure no run has (a short run) is left out
                cells.append((head, unit, vals, max(len(head), len(unit), *(len(v) for v in vals))))
        if not cells:
            continue
        chunks, cur, used = [], [], name_w
        for c in cells:                                   # greedy: as many columns as fit the width
            if cur and used + 2 + c[3] > width:
                chunks.append(cur)
                cur, used = [], name_w
            cur.append(c)
            used += 2 + c[3]
        if cur:
            chunks.append(cur)
        for i, chunk in enumerate(chunks):
            head = ["scenario"] + [c[0] for c in chunk]
            units = [""] + [c[1] for c in chunk]
            rows = [[n] + [c[2][j] for c in chunk] for j, n in enumerate(names)]
            rows = [r for r in rows if any(r[1:])]         # a run without any figure of this group is left out
            t = title if len(chunks) == 1 else f"{title} ({i + 1}/{len(chunks)})"
            out += _render(t if len(t) <= width else t[:width - 3] + "...", rows, head, units) + [""]
    return out


def format_runs(heading: str, runs: dict[str, Run], groups, legend: list[str]) -> str:
    """A family's report text: ``heading``, the ``groups`` tables of every run (``tables``), the failed runs with
    their errors, then the ``legend`` lines."""
    out = [heading, ""] + tables(runs, groups)
    notes = [f"  {name}: {run.error}" for name, run in runs.items() if run.error]
    if notes:
        out += ["failed runs:"] + notes
    return "\n".join(out + list(legend))


# ------------------------------------------------------------------ plots

def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt




def positive(t, y):
    """(t, y) for a log axis: t > 0 only (at t = 0 the errors and the energy are exactly zero), and y <= 0 left out
    (NaN), so the axis starts where the data do, not at an invented floor."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    keep = t > 0
    y = np.where(y > 0, y, np.nan)[keep]
    return t[keep], y


LOG_DECADES = 8     # a log panel shows at most this many decades below its largest value


def log_floor(ax, decades: int = LOG_DECADES) -> None:
    """The lower limit of a log panel set by its data: their smallest positive value, or ``decades`` below their
    largest when they span more (the energy of an arm starting from rest is ~1e-35 J in the first millisecond)."""
    ys = [np.asarray(ln.get_ydata(), dtype=float) for ln in ax.get_lines()]
    ys = np.concatenate([y[np.isfinite(y) & (y > 0)] for y in ys]) if ys else np.array([])
    if ys.size:
        lo = max(ys.min(), ys.max() * 10.0 ** -decades)
        ax.set_ylim(bottom=10.0 ** math.floor(math.log10(lo)))














def save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path


