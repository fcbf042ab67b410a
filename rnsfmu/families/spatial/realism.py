"""The realism study (issue 19): the spatial laws on an arm as it really is, by ``rnsfmu report --realism``.

Every law of the Panda study and the two deployable ones (``LAWS``) under each condition of ``CONDITIONS``:

* ``exact``: the controller's model is the plant's (the joint stops on, as in every condition: they act only
  outside a range);
* ``friction``: the plant's joint friction on (Gaz et al. 2019, ``joint_friction.*``), unknown to the controller;
* ``payload``: 0.5 kg at the TCP (``payload.mass``), unknown to the controller;
* ``inertial``: ``draws`` random draws (seeded, the same draws for every law) of +-10 % on all 35 inertial
  parameters of the controller's model (per link: the mass, the three CoM coordinates, one factor on the inertia
  tensor; each factor uniform in [0.9, 1.1]), the plant true;
* ``inertial+friction+payload``: the draws with the friction and the payload (the issue's done-when condition);
* ``all``: that with the FCI gravity mode (``fci_gravity``: the robot adds its gravity compensation, the law
  omits its own) and the one-cycle delay: on the FMU engine the spatial sensor FMU (``SENSOR``: encoder
  quantisation, noise on theta_dot and on the force estimate, the measurements one sample late; Gauss-Seidel), on
  the reference engine, which has no sensor, the one-sample delay (Jacobi) without noise (the column ``noise``).

Figures of one run (``run_figures``; "after 1 s": from t = 1 s, when the force ramp is done): max TCP error in the
plane after 1 s [m], max orientation error after 1 s [rad], max force error after 1 s [N], |theta - theta0|
0.25 s after each circle [rad], the smallest margin to a joint limit over the run [rad] (negative: outside),
limit contacts (joints that reached a stop), max |tau_motor| / effort (tau_motor = the command plus the robot's
gravity compensation in the FCI mode), peak |qd_k| / its limit. Over the draws: median and 90th percentile, the
share of the runs that leave a range, and ``done``: the share that meet every point of the issue's done-when
(every joint in its range, |theta - theta0| <= 0.1 rad after the third circle, TCP error <= 1 mm and force error
<= 0.1 N after 1 s).

Engine: ``reference`` (the CasADi functions in Python; equals the FMU run to 1e-9) or ``fmpy`` (the FMUs through
each run's .ssp; ~10x faster once the FMUs are built). With ``workers`` > 1 the runs go to a Dask LocalCluster of
that many processes, as ``rnsfmu sweep``'s (``sweep.dask_client``; the workers' messages in
``realism_workers.log``); with one, they run in this process.
"""
from __future__ import annotations

import csv
import json
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...sampling import UnstableRun
from ...scenarios import load_scenario
from ...sweep import dask_client
from .scenarios import table_plant
from .study import compute_metrics

LAWS = (("OS-C", "panda-os"), ("OS-C + posture", "panda-os-posture"), ("RNS-C", "panda-rns"),
        ("RNS-C + (21)", "panda-rns21"), ("RNS-C + (23)", "panda-rns23"), ("OS-C deploy", "panda-os-deploy"),
        ("RNS-C deploy", "panda-rns-deploy"))
PAYLOAD_KG = 0.5
ERROR = 0.10
FRICTION = {"joint_friction.on": 1.0}
PAYLOAD = {"payload.mass": PAYLOAD_KG}
STOPS = {"joint_stop.on": 1.0}
FCI = {"fci_gravity": 1.0}
# the sensor of the "all" condition on the FMU engine (the spatial sensor FMU, docs/realism.md): a 1e-5 rad encoder,
# 5e-3 rad/s noise on theta_dot, 0.2 N on the force estimate (a Franka's external-wrench estimate is no force
# sensor), the measurements one sample late (the one-cycle delay of the 1 kHz loop); the seed is the draw's.
# The reference engine has no sensor: there "all" has the one-sample delay (Jacobi) and no noise.
SENSOR = {"sensor.encoder.resolution": 1e-5, "sensor.noise.theta_dot_std": 5e-3, "sensor.noise.f_std": 0.2,
          "sensor.delay.samples": 1}
CONDITIONS = ("exact", "friction", "payload", "inertial", "inertial+friction+payload", "all")
DRAWN = ("inertial", "inertial+friction+payload", "all")
# the done-when of issue 19
DONE = {"drift_3": 0.1, "position_error": 1e-3, "force_error": 0.1}
FIGURES = ("position_error", "orientation_error", "force_error", "drift_1", "drift_2", "drift_3", "limit_margin",
           "limit_contacts", "tau_ratio", "qd_ratio")


@dataclass(frozen=True)
class RunSpec:
    law: str
    scenario: str
    condition: str
    draw: int                 # 0 for the undrawn conditions, 1.. for the draws
    overrides: dict = field(default_factory=dict)


def inertial_draws(draws: int, seed: int = 19, error: float = ERROR, arm: str = "panda") -> list[dict]:
    """``draws`` sets of model.NAME overrides: each link's mass, CoM x/y/z and inertia tensor (one factor) times
    an independent uniform factor in [1 - error, 1 + error]."""
    lay = table_plant(arm).arm.layout
    names, values = [p.name for p in lay.parameters], lay.values
    n = table_plant(arm).n
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        ov = {}
        for k in range(1, n + 1):
            f = rng.uniform(1 - error, 1 + error, 5)
            for j, key in enumerate(("mass", "com_x", "com_y", "com_z")):
                name = f"link{k}.{key}"
                ov[f"model.{name}"] = float(values[names.index(name)] * f[j])
            for key in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"):
                name = f"link{k}.{key}"
                ov[f"model.{name}"] = float(values[names.index(name)] * f[4])
        out.append(ov)
    return out


def run_specs(draws: int = 20, seed: int = 19, laws=LAWS, conditions=CONDITIONS, engine: str = "reference"
              ) -> list[RunSpec]:
    """Every run of the study (laws x conditions, the draws for the drawn conditions)."""
    dr = inertial_draws(draws, seed)
    late = {"delay": True} if engine == "reference" else SENSOR
    extra = {"exact": {}, "friction": FRICTION, "payload": PAYLOAD, "inertial": {},
             "inertial+friction+payload": {**FRICTION, **PAYLOAD}, "all": {**FRICTION, **PAYLOAD, **FCI, **late}}
    out = []
    for label, name in laws:
        for cond in conditions:
            base = {**STOPS, **extra[cond]}
            if cond in DRAWN:
                for i, d in enumerate(dr, start=1):
                    seed_i = {"sensor.noise.seed": float(i)} if "sensor.delay.samples" in base else {}
                    out.append(RunSpec(label, name, cond, i, {**base, **d, **seed_i}))
            else:
                out.append(RunSpec(label, name, cond, 0, base))
    return out


def run_figures(table, s) -> dict[str, float]:
    """The study's figures of one run (module docstring) from its Table and resolved scenario ``s``."""
    plant = table_plant(s.arm)
    desc = plant.desc
    m = compute_metrics(table, s)
    t = table["t"]
    after = t >= 1.0 - 1e-9
    th, qd, tau = table.group("theta"), table.group("theta_dot"), table.group("tau_cmd")
    lo, hi = np.array([j.lower for j in desc.joints]), np.array([j.upper for j in desc.joints])
    margin = np.minimum(th - lo, hi - th)
    names = list(s.plant_names)
    fci = s.q[names.index("fci_gravity")] > 0.5 if "fci_gravity" in names else False
    if fci:                          # the motor torque: the robot adds g(q) of the true arm
        g = plant.arm.functions()["g"].map(len(t))(th.T, np.tile(np.asarray(s.q[:s.arm_np])[:, None], (1, len(t))))
        tau = tau + np.array(g).T
    eff = np.array([j.effort for j in desc.joints])
    vel = np.array([j.velocity for j in desc.joints])
    f_err = np.abs(table["f_des"] - table["f_normal"])
    out = {"position_error": float(np.max(table["position_error"][after])),
           "orientation_error": float(np.max(table["orientation_error"][after])),
           "force_error": float(np.max(f_err[after])),
           "limit_margin": float(np.min(margin)),
           "limit_contacts": float(np.sum(np.any(margin < 0, axis=0))),
           "tau_ratio": float(np.max(np.abs(tau) / eff)),
           "qd_ratio": float(np.max(np.abs(qd) / vel)),
           "finite": m["finite"]}
    for i in (1, 2, 3):
        out[f"drift_{i}"] = m.get(f"drift_{i}", math.nan)
    return out


def done(fig: dict) -> bool:
    """Every point of the issue's done-when holds for this run."""
    return (fig.get("finite", 0) > 0.5 and fig["limit_margin"] >= 0 and fig["drift_3"] <= DONE["drift_3"]
            and fig["position_error"] <= DONE["position_error"] and fig["force_error"] <= DONE["force_error"])


def run_one(spec: RunSpec, engine: str = "reference") -> dict:
    """One run: its figures (or its error) as a row."""
    ov = dict(spec.overrides)
    delay = bool(ov.pop("delay", False))
    row = {"law": spec.law, "scenario": spec.scenario, "condition": spec.condition, "draw": spec.draw,
           "noise": float(any(k.startswith("sensor.noise") for k in ov)), "status": "ok", "seconds": math.nan}
    t0 = time.perf_counter()
    try:
        s = load_scenario(spec.scenario, **ov)
        if engine == "reference":
            from .study import simulate
            table = simulate(s, delay=delay, progress=False)
        else:                        # the FMUs were built before the study (run_study); each run its own .ssp
            from ...engines import build_dir, pack, run_ssp
            with tempfile.TemporaryDirectory(prefix="rnsfmu-realism-") as tmp:
                table = run_ssp(s, "jacobi" if delay else "gauss-seidel", ssp=pack(s, build_dir() / "fmus", tmp))
        row.update(run_figures(table, s))
    except UnstableRun as exc:
        row["status"] = f"unstable at {exc.time:.3f} s: {exc.quantity}"
    except Exception as exc:  # noqa: BLE001 - one failed run is a row, not the end of the study
        row["status"] = f"error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    row["seconds"] = time.perf_counter() - t0
    row["done"] = float(row["status"] == "ok" and done(row))
    return row


def _runner(args):
    return run_one(*args)


def _finished(specs, engine: str, workers: int, log: Path):
    """The rows of ``specs``' runs as they finish: in this process (one worker), else on ``workers`` Dask worker
    processes."""
    if workers <= 1:
        for sp in specs:
            yield _runner((sp, engine))
        return
    from dask.distributed import as_completed
    with dask_client(workers, log) as client:
        futures = [client.submit(_runner, (sp, engine), pure=False) for sp in specs]
        for fut in as_completed(futures):
            yield fut.result()


def run_study(out_dir, draws: int = 20, seed: int = 19, engine: str = "reference", workers: int = 1,
              laws=LAWS, conditions=CONDITIONS, say=print) -> list[dict]:
    """Run the study (resuming: rows already in ``out_dir/realism_runs.csv`` are kept) and write its files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "realism_runs.csv"
    have = {}
    if path.is_file():
        with path.open() as fh:
            for r in csv.DictReader(fh):
                have[(r["law"], r["condition"], int(r["draw"]))] = _typed(r)
    specs = [sp for sp in run_specs(draws, seed, laws, conditions, engine)
             if (sp.law, sp.condition, sp.draw) not in have]
    rows = list(have.values())
    say(f"realism: {len(specs)} runs to do ({len(rows)} kept), engine {engine}, {workers} worker(s)")
    if engine != "reference" and specs:              # build (or reuse) the FMUs once, the sensor's among them
        from ...engines import build_dir, ensure_fmus
        from ...scenarios import load_scenario
        by_arm = {load_scenario(sp.scenario).arm: sp.scenario for sp in specs}    # the laws of an arm share them
        for name in by_arm.values():
            ensure_fmus(load_scenario(name, **SENSOR), build_dir() / "fmus",
                        say=lambda text: say(f"realism: {text}"))
    order = {(sp.law, sp.condition, sp.draw): i for i, sp in enumerate(run_specs(draws, seed, laws, conditions,
                                                                              engine))}
    for i, row in enumerate(_finished(specs, engine, workers, out / "realism_workers.log"), start=1):
        rows.append(row)
        rows.sort(key=lambda r: order.get((r["law"], r["condition"], r["draw"]), len(order)))  # the specs' order
        _write_rows(path, rows)
        say(f"  [{i}/{len(specs)}] {row['law']} | {row['condition']} | draw {row['draw']}: {row['status']} "
            f"({row['seconds']:.1f} s)")
    table = format_table(rows)
    (out / "realism_table.md").write_text(table + "\n")
    (out / "realism_summary.json").write_text(json.dumps(summary(rows), indent=1))
    return rows


COLUMNS = ["law", "scenario", "condition", "draw", "status", "noise", "done", "seconds", "finite", *FIGURES]


def _write_rows(path: Path, rows: list[dict]) -> None:
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in COLUMNS})
    tmp.replace(path)


def _typed(r: dict) -> dict:
    out = dict(r)
    out["draw"] = int(r["draw"])
    for k in COLUMNS[5:]:
        try:
            out[k] = float(r[k])
        except (TypeError, ValueError):
            out[k] = math.nan
    return out


def summary(rows: list[dict]) -> dict:
    """{law: {condition: {figure: (median, p90) or value, 'runs', 'failed', 'out_of_range', 'done'}}}."""
    out: dict = {}
    for r in rows:
        out.setdefault(r["law"], {}).setdefault(r["condition"], []).append(r)
    res: dict = {}
    for law, conds in out.items():
        for cond, rs in conds.items():
            ok = [r for r in rs if r["status"] == "ok"]
            d = {"runs": len(rs), "failed": len(rs) - len(ok),
                 "out_of_range": sum(1 for r in ok if r["limit_margin"] < 0) + len(rs) - len(ok),
                 "done": sum(1 for r in ok if r["done"] > 0.5)}
            for f in FIGURES:
                v = np.array([r[f] for r in ok], dtype=float)
                q = 10 if f == "limit_margin" else 90          # the worse tail: small margins, large errors
                d[f] = (float(np.median(v)), float(np.percentile(v, q))) if len(v) else (math.nan, math.nan)
            res.setdefault(law, {})[cond] = d
    return res


def _g(x: float) -> str:
    if not np.isfinite(x):
        return "-"
    return f"{x:.2g}" if abs(x) < 1e-2 or abs(x) >= 100 else f"{x:.3g}"


def format_table(rows: list[dict]) -> str:
    """The study's table: one row per law and condition; over draws median / p90, the out-of-range and done counts."""
    s = summary(rows)
    head = ("| law | condition | runs | TCP error after 1 s mm | orient. error after 1 s mrad | force error after 1 s N "
            "| \\|theta - theta0\\| after circle 1 / 2 / 3 rad | smallest limit margin rad | limit contacts "
            "| max tau/limit | peak qd/limit | out of range | done |")
    lines = [head, "|" + "---|" * 13]
    order = [lab for lab, _ in LAWS] + sorted(set(s) - {lab for lab, _ in LAWS})
    for law in order:
        if law not in s:
            continue
        for cond in CONDITIONS:
            if cond not in s[law]:
                continue
            d = s[law][cond]
            drawn = d["runs"] > 1

            def cell(f, scale=1.0):
                med, p90 = d[f]
                return f"{_g(med * scale)} / {_g(p90 * scale)}" if drawn else _g(med * scale)
            drift = " / ".join(_g(d[f"drift_{i}"][0]) for i in (1, 2, 3))
            if drawn:
                drift += f" (p90 {_g(d['drift_3'][1])})"
            failed = f" ({d['failed']} failed)" if d["failed"] else ""
            lines.append(f"| {law} | {cond} | {d['runs']}{failed} "
                         f"| {cell('position_error', 1e3)} | {cell('orientation_error', 1e3)} | {cell('force_error')} "
                         f"| {drift} | {cell('limit_margin')} | {cell('limit_contacts')} | {cell('tau_ratio')} "
                         f"| {cell('qd_ratio')} | {d['out_of_range']}/{d['runs']} | {d['done']}/{d['runs']} |")
    notes = ("Drawn conditions: median / 90th percentile over the draws (the smallest limit margin: median / 10th "
             "percentile; the drift: the medians after each circle, then the 90th percentile after the third). "
             "out of range: runs in which a joint left its range (or the run failed); done: runs meeting every "
             "point of issue 19's done-when (in range, drift <= 0.1 rad after circle 3, TCP error <= 1 mm and "
             "force error <= 0.1 N after 1 s).")
    return "\n".join(lines) + "\n\n" + notes


def add_arguments(p) -> None:
    p.add_argument("--realism-draws", type=int, default=20, help="realism study: draws of the inertial error")
    p.add_argument("--realism-seed", type=int, default=19, help="realism study: seed of the draws")
    p.add_argument("--realism-workers", type=int, default=1,
                   help="realism study: Dask worker processes (1: the runs in this process)")
    p.add_argument("--realism-laws", default=None, help="realism study: only these laws (comma-separated "
                   "scenario names, e.g. panda-os-deploy,panda-rns-deploy)")
    p.add_argument("--realism-conditions", default=None, help=f"realism study: only these conditions "
                   f"(comma-separated: {', '.join(CONDITIONS)})")


def cmd_realism(args, usage_error=ValueError) -> int:
    """``rnsfmu report --realism``: check the options (``usage_error`` for bad ones), run, print the table."""
    if args.engine not in ("reference", "fmpy"):
        raise usage_error(f"--realism runs on --engine reference or fmpy, not {args.engine!r} (the one-cycle delay "
                          f"is one of its conditions)")
    if args.realism_draws < 1 or args.realism_workers < 1:
        raise usage_error("--realism-draws and --realism-workers must be >= 1")
    if args.assignments or args.scenarios or args.spatial or args.flex or args.m0_sweep is not None or args.delay:
        raise usage_error("--realism takes no --set, --scenarios, --spatial, --flex, --m0-sweep or --delay: its runs "
                          "and conditions are its own (--realism-laws, --realism-conditions)")
    laws = LAWS
    if args.realism_laws:
        want = [w.strip() for w in args.realism_laws.split(",") if w.strip()]
        bad = [w for w in want if w not in {n for _, n in LAWS}]
        if bad:
            raise usage_error(f"--realism-laws: unknown {', '.join(bad)}; valid: {', '.join(n for _, n in LAWS)}")
        laws = tuple(lw for lw in LAWS if lw[1] in want)
    conditions = CONDITIONS
    if args.realism_conditions:
        want = [w.strip() for w in args.realism_conditions.split(",") if w.strip()]
        bad = [w for w in want if w not in CONDITIONS]
        if bad:
            raise usage_error(f"--realism-conditions: unknown {', '.join(bad)}; valid: {', '.join(CONDITIONS)}")
        conditions = tuple(c for c in CONDITIONS if c in want)
    out = Path(args.out if args.out is not None else "results") / "realism"
    rows = run_study(out, args.realism_draws, args.realism_seed, args.engine, args.realism_workers, laws, conditions)
    print(format_table([r for r in rows if r["condition"] in conditions and r["scenario"] in {n for _, n in laws}]))
    print(f"wrote {out / 'realism_runs.csv'}, realism_table.md, realism_summary.json")
    return 0
