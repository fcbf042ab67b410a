"""``rnsfmu sweep-report DIR``: degradation curves and a markdown table of a sweep's rows (``rnsfmu.sweep``).

Rows are grouped by their ``label`` (``rnsfmu sweep --label``), then by scenario; the x axis of a label is the
error level (the ``rel:`` spread of its SPECs) when its rows have several levels, else its one varied parameter
(the distinct values, or 8 bins of a continuous spread). Per point: the runs, the divergence rate
(diverged / (ok + diverged)) and, over the ``ok`` runs, the median and 90th percentile of each figure (peak and
residual |theta_dot|, tangential and force errors; study 2: the null-space velocity at the end; spatial:
position error and drift). ``invalid`` / ``fmi_error`` / ``error`` runs are counted, never averaged.

The paired table compares the laws at the same points (planar OS-C and RNS-C runs share the design's points):
the median of OS-C's figure / RNS-C's and the share of points where OS-C's is the larger.

Writes DIR/report/robustness.md (the tables) and DIR/report/<label>.png (one panel per figure, one colour per
scenario, median solid and p90 dashed), and prints the table.
"""
from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import numpy as np

from .controller.kinds import KINDS
from .sweep import SweepError, read_rows

# (column, heading, unit, scale) in the order shown; a figure no row has is left out
FIGURES = [
    ("peak_qd_norm", "peak \\|qd\\|", "rad/s", 1.0),
    ("residual_qd_norm", "residual \\|qd\\|", "rad/s", 1.0),
    ("nullspace_qd_end", "null-space qd at end", "rad/s", 1.0),
    ("max_tangential_error", "max tangential err", "mm", 1e3),
    ("max_position_error", "max position err", "mm", 1e3),
    ("max_force_error_after_1s", "max force err (t>1 s)", "N", 1.0),
    ("final_drift", "final drift", "rad", 1.0),
]
def _num(v) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x


def _varied(rows) -> list[str]:
    """The varied override names of these rows (the sweep records them in ``varied``)."""
    names = []
    for r in rows:
        for k in str(r.get("varied") or "").split(","):
            if k and k not in names:
                names.append(k)
    return names


def _axis(rows):
    """(name, key(row) -> x, log) of a label's x axis."""
    levels = sorted({_num(r.get("level")) for r in rows if not math.isnan(_num(r.get("level")))})
    if len(levels) > 1:
        return "error level [%]", (lambda r: 100 * _num(r.get("level"))), False
    varied = _varied(rows)
    if not varied:
        return "run", (lambda r: 0.0), False
    # the x axis: the first varied name that is not the controller's model (whose spread is the level)
    name = next((n for n in varied if not n.startswith("model.")), varied[0])
    xs = np.array([_num(r.get(name)) for r in rows])
    xs = xs[np.isfinite(xs)]
    distinct = np.unique(xs)
    log = bool(len(distinct) > 1 and distinct.min() > 0 and distinct.max() / distinct.min() >= 20)
    if len(distinct) <= 12:
        return name, (lambda r: _num(r.get(name))), log
    edges = np.geomspace(distinct.min(), distinct.max(), 9) if log else np.linspace(distinct.min(), distinct.max(), 9)
    centres = np.sqrt(edges[:-1] * edges[1:]) if log else 0.5 * (edges[:-1] + edges[1:])

    def binned(r):
        x = _num(r.get(name))
        if not math.isfinite(x):
            return math.nan
        return float(centres[min(max(int(np.searchsorted(edges, x, side="right")) - 1, 0), len(centres) - 1)])
    return f"{name} (bin centre)", binned, log


def summarise(rows) -> list[dict]:
    """One record per (label, scenario, x): counts, divergence rate, median / p90 of every figure."""
    out = []
    by_label: dict[str, list] = {}
    for r in rows:
        by_label.setdefault(r.get("label") or "", []).append(r)
    for label, lrows in by_label.items():
        axis, key, log = _axis(lrows)
        figs = [f for f in FIGURES if any(math.isfinite(_num(r.get(f[0]))) for r in lrows)]
        for sc in sorted({r["scenario"] for r in lrows}):
            srows = [r for r in lrows if r["scenario"] == sc]
            xs = sorted({key(r) for r in srows if math.isfinite(key(r))})
            for x in xs:
                pts = [r for r in srows if key(r) == x]
                ok = [r for r in pts if r.get("status") == "ok"]
                div = [r for r in pts if r.get("status") == "diverged"]
                rec = {"label": label, "axis": axis, "log": log, "scenario": sc, "law": pts[0].get("law"), "x": x,
                       "runs": len(pts), "ok": len(ok), "diverged": len(div),
                       "other": len(pts) - len(ok) - len(div),
                       "divergence_rate": len(div) / (len(ok) + len(div)) if ok or div else math.nan, "figures": {}}
                for col, head, unit, scale in figs:
                    v = np.array([_num(r.get(col)) for r in ok]) * scale
                    v = v[np.isfinite(v)]
                    rec["figures"][col] = (float(np.median(v)) if v.size else math.nan,
                                           float(np.percentile(v, 90)) if v.size else math.nan)
                out.append(rec)
    return out


PAIRED = [("max_tangential_error", "tangential err"), ("max_position_error", "position err"),
          ("max_force_error_after_1s", "force err (t>1 s)"), ("residual_qd_norm", "residual \\|qd\\|"),
          ("final_drift", "final drift")]


def _pair_key(r) -> tuple:
    """Rows of the two laws at the same point: the scenario's name without its law ('study1-os' -> 'study1')."""
    parts = [p for p in str(r["scenario"]).split("-") if p not in KINDS]
    return ("-".join(parts), r.get("label"), r.get("vary"), r.get("sample"), r.get("seed"))


def paired(rows) -> list[dict]:
    """OS-C against RNS-C at the same points (the same sample of the same design, both ok): per (label, study,
    x) the median ratio OS/RNS of each figure and the share of points where OS-C's is the larger."""
    by = {}
    for r in rows:
        if r.get("status") == "ok" and r.get("law") in KINDS:
            by.setdefault(_pair_key(r), {})[r["law"]] = r
    out = {}
    by_label: dict = {}
    for r in rows:
        by_label.setdefault(r.get("label") or "", []).append(r)
    axes = {label: _axis(lrows) for label, lrows in by_label.items()}
    for key, laws in by.items():
        if set(laws) != set(KINDS):
            continue
        os_, rns = laws["os"], laws["rns"]
        label = key[1] or ""
        axis, xkey, _ = axes[label]
        rec = out.setdefault((label, key[0], xkey(os_)), {"label": label, "study": key[0], "axis": axis,
                                                           "x": xkey(os_), "pairs": 0, "ratios": {}})
        rec["pairs"] += 1
        for col, _ in PAIRED:
            a, b = _num(os_.get(col)), _num(rns.get(col))
            if math.isfinite(a) and math.isfinite(b) and b > 0:
                rec["ratios"].setdefault(col, []).append(a / b)
    res = []
    for (label, study, x), rec in sorted(out.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2])):
        rec["figures"] = {col: (float(np.median(v)), float(np.mean(np.array(v) > 1.0))) for col, v in
                          rec.pop("ratios").items()}
        res.append(rec)
    return res


def paired_markdown(recs: list[dict]) -> str:
    if not recs:
        return ""
    lines = []
    for label in dict.fromkeys(r["label"] for r in recs):
        rs = [r for r in recs if r["label"] == label]
        cols = [c for c in PAIRED if any(c[0] in r["figures"] for r in rs)]
        lines.append(f"\n**{label or '(no label)'}: OS-C / RNS-C at the same points** (median ratio; in brackets "
                     f"the share of points where OS-C's is larger)\n")
        head = ["study", rs[0]["axis"], "pairs"] + [h for _, h in cols]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join(["---"] * len(head)) + "|")
        for r in rs:
            cells = [r["study"], _fmt(r["x"]), str(r["pairs"])]
            for col, _ in cols:
                med, share = r["figures"].get(col, (math.nan, math.nan))
                cells.append(f"{_fmt(med)} ({100 * share:.0f} %)" if math.isfinite(med) else "-")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines).lstrip("\n") + "\n"


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    a = abs(v)
    if a != 0 and (a < 1e-3 or a >= 1e5):
        return f"{v:.2e}"
    return f"{v:.4g}"


def markdown(summary: list[dict]) -> str:
    lines = []
    for label in dict.fromkeys(r["label"] for r in summary):
        recs = [r for r in summary if r["label"] == label]
        cols = [f for f in FIGURES if any(f[0] in r["figures"] for r in recs)]
        axis = recs[0]["axis"]
        lines.append(f"\n**{label or '(no label)'}** (x = {axis}; median / p90 over the ok runs)\n")
        head = ["scenario", axis, "runs", "ok", "diverged %"] + [f"{h} [{u}]" for _, h, u, _ in cols]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join(["---"] * len(head)) + "|")
        for r in recs:
            cells = [r["scenario"], _fmt(r["x"]), str(r["runs"]), str(r["ok"]),
                     _fmt(100 * r["divergence_rate"]) if not math.isnan(r["divergence_rate"]) else "-"]
            for col, *_ in cols:
                med, p90 = r["figures"].get(col, (math.nan, math.nan))
                cells.append(f"{_fmt(med)} / {_fmt(p90)}")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines).lstrip("\n") + "\n"


def plot(summary: list[dict], out_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = []
    for label in dict.fromkeys(r["label"] for r in summary):
        recs = [r for r in summary if r["label"] == label]
        cols = [f for f in FIGURES if any(f[0] in r["figures"] for r in recs)]
        n = len(cols) + 1
        ncol = min(n, 3)
        nrow = math.ceil(n / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
        axes = axes.ravel()
        scen = list(dict.fromkeys(r["scenario"] for r in recs))
        colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for i, (col, head, unit, _) in enumerate(cols + [("divergence_rate", "diverged", "%", 100)]):
            ax = axes[i]
            for j, sc in enumerate(scen):
                rs = sorted((r for r in recs if r["scenario"] == sc), key=lambda r: r["x"])
                x = [r["x"] for r in rs]
                c = colours[j % len(colours)]
                if col == "divergence_rate":
                    ax.plot(x, [100 * r["divergence_rate"] for r in rs], "o-", color=c, label=sc)
                else:
                    ax.plot(x, [r["figures"][col][0] for r in rs], "o-", color=c, label=f"{sc} median")
                    ax.plot(x, [r["figures"][col][1] for r in rs], "--", color=c, alpha=0.7, label=f"{sc} p90")
            ax.set_title(f"{head.replace(chr(92), '')} [{unit}]", fontsize=9)
            ax.set_xlabel(recs[0]["axis"], fontsize=8)
            if recs[0]["log"]:
                ax.set_xscale("log")
            if col != "divergence_rate":
                vals = [v for r in recs for v in r["figures"].get(col, ()) if v and math.isfinite(v) and v > 0]
                if vals and max(vals) / min(vals) > 100:
                    ax.set_yscale("log")
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
        for ax in axes[n:]:
            ax.axis("off")
        axes[0].legend(fontsize=6)
        fig.suptitle(f"model-uncertainty sweep: {label or '(no label)'}", fontsize=10)
        fig.tight_layout()
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", label or "sweep")
        path = out_dir / f"{safe}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def report(sweep_dir, out=None) -> tuple[str, list[Path]]:
    sweep_dir = Path(sweep_dir)
    rows = read_rows(sweep_dir)
    if not rows:
        raise FileNotFoundError(f"{sweep_dir}: no sweep rows (runs.jsonl); run `rnsfmu sweep ... --out {sweep_dir}`")
    if out is None:
        out = sweep_dir / "report"
        if out.is_symlink() or (out.exists() and not out.is_dir()):
            raise SweepError(f"{out} is a symbolic link or not a folder: the report is written only inside "
                             f"{sweep_dir}; remove it or give --out")
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"--out {out}: {exc.strerror or exc}") from None
    summary = summarise(rows)
    text = markdown(summary)
    pairs = paired_markdown(paired(rows))
    if pairs:
        text += "\n" + pairs
    (out / "robustness.md").write_text(text, encoding="utf-8")
    return text, plot(summary, out)


def add_arguments(p) -> None:
    p.add_argument("dir", type=Path, metavar="DIR", help="the folder of `rnsfmu sweep --out DIR`")
    p.add_argument("--out", type=Path, metavar="DIR", help="where the table and PNGs go (default DIR/report)")


def cmd_sweep_report(args) -> int:
    try:
        text, paths = report(args.dir, args.out)
    except (FileNotFoundError, SweepError) as exc:
        print(f"rnsfmu sweep-report: {exc}", file=sys.stderr)
        return 2
    print(text)
    print("plots:\n" + "\n".join(f"  {p}" for p in paths))
    print(f"table: {(args.out or args.dir / 'report') / 'robustness.md'}")
    return 0
