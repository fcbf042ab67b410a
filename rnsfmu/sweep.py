"""Model-uncertainty sweeps (``rnsfmu sweep``): many runs of one .ssp per scenario, each with its own parameter set.

Convention (docs/robustness.md): the PLANT carries the true parameters, the scenario's; the CONTROLLER's own
model of the arm is perturbed. An arm parameter named in ``--vary`` (``link2.mass``, ``link*.com_x``,
``base.mass`` ...) is the controller's model (``model.NAME``), relative error = model value / true value - 1.
Any other name the scenario accepts (``surface.stiffness``, ``kp``, ``sampling_period``, ``delay`` ...,
``rnsfmu params SCENARIO``) is varied as it is: ``surface.stiffness`` is the plant's contact (the environment),
``plant.link2.mass`` the true arm (and the controller's model with it).

A run = the scenario resolved with its overrides (``load_scenario(name, **overrides)``: every check of a
scenario applies), turned into parameter sets: the FMU parameters whose values differ from the scenario's own
go into one ``.ssv`` per component, applied on top of the scenario's ``.ssp`` (``ssp.simulate(...,
parameter_sets=...)``); the .ssp and its FMUs are built and packed once, in the client; the sampling period is
the communication step, ``delay`` picks Jacobi. The figures are ``engines.metrics`` of the run's table.

SPEC (``--vary NAME=SPEC``):

* ``rel:S``  true value x (1 + u), u uniform in [-S, S]      (S >= 0; e.g. ``rel:0.2`` = +-20 %)
* ``abs:S``  true value + u, u uniform in [-S, S]
* ``lin:A..B``  uniform in [A, B];  ``log:A..B``  log-uniform in [A, B] (0 < A <= B)
* ``[a,b,c]``  one of the values (numbers or true/false);  a single number: that value
* NAME may be a glob (``link*.mass``: one independent dimension per name) and ``{a,b}`` ties names that share
  one sample (``link*.{iyy,izz}``: per link, iyy and izz get the same relative error, so the inertia stays
  physical).

Design: Latin hypercube (``--design lhs``, default; ``--samples N`` points, scipy.stats.qmc seeded with
``--seed``) or the full grid (``--design grid``: the lists' values, ``--samples`` points across each range).
Every scenario gets the same points (paired runs across laws).

Status of a run: ``ok``; ``diverged`` (the recorded |theta_dot| exceeded ``DIVERGE_QD`` rad/s or became
non-finite, whether the run then finished or an FMU stopped it); ``fmi_error`` (an FMU or the runner refused,
with the first line of the FMU's message); ``invalid`` (the scenario refused the values, e.g. an inertia off
the triangle inequality); ``error`` (anything else, with its message). No run's failure stops the sweep.

Table: ``DIR/runs.jsonl`` gets one line per finished run as it finishes (flushed and fsynced), keyed by
``run_id`` (a hash of scenario, the varied values, seed and sample index); a rerun with the same DIR skips the
runs already there (a torn last line of a killed sweep is dropped and that run redone); ``DIR/runs.csv`` (one
row per run, every column) is rewritten from it at the end and on Ctrl-C. ``DIR/sweeps.jsonl``: one summary per
invocation (runs, workers, wall time, runs/s).

Distribution: Dask distributed only. ``--scheduler ADDRESS`` connects to a running cluster
(``dask scheduler`` / ``dask worker ADDRESS`` on the machines, each with rnsfmu installed); otherwise a
``LocalCluster(n_workers=--workers, threads_per_worker=1, processes=True)``. The .ssp archives are sent to the
workers (``Client.scatter``), so workers need no shared file system.
"""
from __future__ import annotations

import fnmatch
import functools
import hashlib
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

DIVERGE_QD = 100.0          # rad/s: a recorded |theta_dot| above this (or non-finite) = the run diverged
TABLE = "runs.jsonl"
CSV = "runs.csv"
SUMMARIES = "sweeps.jsonl"
DESIGNS = ("lhs", "grid")
MAX_RUNS = 200_000
# settings that are not one number (or name a different system): not sweepable
_NOT_SWEPT = {"description", "arm", "controller", "theta0_deg", "theta0", "theta_dot0", "theta_dot0_a",
              "waypoints_deg", "waypoints", "durations", "segments"}
_BOOL = {"true": True, "false": False, "on": True, "off": False, "yes": True, "no": False}


class SweepError(ValueError):
    """A bad --vary SPEC or NAME, scenario or option: one line, listing the valid ones."""


# --------------------------------------------------------------------------- SPEC and NAME

@dataclass(frozen=True)
class Spec:
    kind: str                   # rel | abs | lin | log | list | value
    a: float = 0.0              # rel/abs: S; lin/log: A
    b: float = 0.0              # lin/log: B
    values: tuple = ()          # list / value
    text: str = ""

    def sample(self, u: float, true: float | None):
        """The value at the unit coordinate u in [0, 1) (``true``: the scenario's value, for rel/abs)."""
        if self.kind in ("list", "value"):
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        if self.kind == "rel":
            return true * (1.0 + self.a * (2.0 * u - 1.0))
        if self.kind == "abs":
            return true + self.a * (2.0 * u - 1.0)
        if self.kind == "lin":
            return self.a + (self.b - self.a) * u
        return math.exp(math.log(self.a) + (math.log(self.b) - math.log(self.a)) * u)

    def grid(self, n: int) -> list[float]:
        """Unit coordinates of the grid (lists: one per value; ranges: n points, ends included)."""
        if self.kind in ("list", "value"):
            k = len(self.values)
            return [(i + 0.5) / k for i in range(k)]
        if n == 1:
            return [0.5]
        return [min(i / (n - 1), 1.0 - 1e-15) if i < n - 1 else 1.0 for i in range(n)]


def _number(text: str, what: str):
    t = text.strip()
    if t.lower() in _BOOL:
        return _BOOL[t.lower()]
    try:
        v = float(t)
    except ValueError:
        raise SweepError(f"{what}: {t!r} is not a number") from None
    if not math.isfinite(v):
        raise SweepError(f"{what}: {t!r} is not finite")
    return v


SPEC_HELP = "rel:S, abs:S, lin:A..B, log:A..B, [a,b,c] or a number"


def parse_spec(text: str, what: str = "SPEC") -> Spec:
    """``rel:0.2``, ``abs:0.01``, ``lin:1e4..1e6``, ``log:1e4..1e6``, ``[a,b,c]`` or a number."""
    t = text.strip()
    bad = f"{what}: {text!r} is not a SPEC; valid: {SPEC_HELP}"
    where_ = f"{what} {t!r}"

    def _number_(x, _what):
        return _number(x, where_)
    m = re.fullmatch(r"(rel|abs):(.+)", t)
    if m:
        s = _number_(m.group(2), what)
        if isinstance(s, bool) or s < 0:
            raise SweepError(f"{what}: the spread of {text!r} must be a number >= 0")
        return Spec(m.group(1), a=float(s), text=t)
    m = re.fullmatch(r"(lin|log):(.+?)\.\.(.+)", t)
    if m:
        a, b = (_number_(x, what) for x in m.group(2, 3))
        if isinstance(a, bool) or isinstance(b, bool) or not a <= b:
            raise SweepError(f"{what}: {text!r}: the range A..B needs numbers A <= B")
        if m.group(1) == "log" and a <= 0:
            raise SweepError(f"{what}: {text!r}: a log range needs 0 < A")
        return Spec(m.group(1), a=float(a), b=float(b), text=t)
    if t.startswith("[") and t.endswith("]"):
        items = [x for x in t[1:-1].split(",") if x.strip()]
        if not items:
            raise SweepError(f"{what}: {text!r} is an empty list")
        return Spec("list", values=tuple(_number_(x, what) for x in items), text=t)
    if re.match(r"^[A-Za-z]+:", t) or ".." in t:
        raise SweepError(bad)
    try:
        return Spec("value", values=(_number_(t, what),), text=t)
    except SweepError:
        raise SweepError(bad) from None


@dataclass(frozen=True)
class Dimension:
    """One sampled coordinate: the names that share it (a ``{a,b}`` tie gives several), their SPEC."""
    names: tuple[str, ...]
    spec: Spec
    pattern: str


@functools.lru_cache(maxsize=None)
def _valid(scenario: str) -> tuple[dict, tuple[str, ...]]:
    """({override name: its scenario value (float, or None when not a number)}, arm parameter names)."""
    from . import cli
    from .scenarios import ScenarioError
    try:
        rows = cli.settable(scenario)
    except ScenarioError as exc:
        raise SweepError(str(exc)) from None
    values = {}
    for r in rows:
        if r.name in _NOT_SWEPT or not r.cli:
            continue
        try:
            v = float(r.default)
        except (TypeError, ValueError):
            v = {"True": 1.0, "False": 0.0, "true": 1.0, "false": 0.0}.get(r.default)
        values[r.name] = v
    arm = tuple(n[len("model."):] for n in values if n.startswith("model."))
    from .scenarios import load_scenario
    if load_scenario(scenario).family == "planar":      # the sensor's (rnsfmu.sensor_system): 0 = no noise
        from .sensor_system import NOISE_NAMES
        values.update({n: 0.0 for n in NOISE_NAMES})
    return values, arm


def _true(scenario: str, name: str):
    """The scenario's value of an override name (plant./controller. prefixes read the plain name's row)."""
    values, _ = _valid(scenario)
    if name in values:
        return values[name]
    if name.startswith("plant."):
        return values.get(name[len("plant."):])
    if name.startswith("controller."):
        from .scenarios import load_scenario
        try:
            return load_scenario(scenario).value(name)
        except Exception:  # noqa: BLE001
            return None
    return None


def _expand(pattern: str, scenario: str) -> list[tuple[str, ...]]:
    """The groups of override names ``pattern`` stands for in ``scenario`` (an arm name -> model.NAME)."""
    values, arm = _valid(scenario)
    names = list(values)
    m = re.search(r"\{([^{}]*)\}", pattern)
    alts = [a.strip() for a in m.group(1).split(",")] if m else [None]
    if m and (len(alts) < 2 or not all(alts)):
        raise SweepError(f"--vary {pattern!r}: a tie {{a,b}} needs two or more names")
    groups: dict[str, list[str]] = {}
    for alt in alts:
        pat = pattern if alt is None else pattern[:m.start()] + alt + pattern[m.end():]
        if pat.startswith(("model.", "plant.", "controller.")):
            cands = [pat]
        else:                       # the convention: an arm parameter is the controller's model
            cands = [f"model.{pat}", pat] if any(fnmatch.fnmatchcase(a, pat) for a in arm) else [pat]
        hits = []
        for c in cands:
            hits = [n for n in names if fnmatch.fnmatchcase(n, c)]
            if c.startswith("plant.") and not hits:
                hits = [c] if c[len("plant."):] in values and c[len("plant."):] not in _NOT_SWEPT else []
            if hits:
                break
        for h in hits:
            stem = h if alt is None else h[:len(h) - len(alt)] + "{}" if h.endswith(alt) else h
            groups.setdefault(stem, []).append(h)
    if not groups:
        valid = sorted(n for n in names if not n.startswith("model.")) + [f"{a} (= model.{a})" for a in arm]
        raise SweepError(f"--vary {pattern!r}: no parameter of scenario {scenario!r} matches; valid names: "
                         f"{', '.join(valid)}")
    out = []
    for stem, hs in groups.items():
        if alts != [None] and len(hs) != len(alts):
            raise SweepError(f"--vary {pattern!r}: {stem!r} has {len(hs)} of the {len(alts)} tied names "
                             f"({', '.join(hs)})")
        out.append(tuple(hs))
    return out


def parse_vary(items: list[str], scenario: str) -> list[Dimension]:
    """``--vary NAME=SPEC`` items -> the dimensions of ``scenario`` (a glob may stand for other names, or more, in
    another scenario: a Panda has 7 links)."""
    dims = []
    seen = set()
    for item in items:
        if "=" not in item:
            raise SweepError(f"--vary expects NAME=SPEC, got {item!r} (SPEC: {SPEC_HELP})")
        pattern, text = (s.strip() for s in item.split("=", 1))
        if not pattern:
            raise SweepError(f"--vary expects NAME=SPEC, got {item!r}")
        spec = parse_spec(text, f"--vary {pattern}")
        for g in _expand(pattern, scenario):
            for n in g:
                if n in seen:
                    raise SweepError(f"--vary: {n} is varied twice")
                seen.add(n)
                if spec.kind in ("rel", "abs") and _true(scenario, n) is None:
                    raise SweepError(f"--vary {pattern}={text}: {n} has no numeric value to be relative to")
            dims.append(Dimension(g, spec, pattern))
    return dims


# --------------------------------------------------------------------------- the design

def design(dims: list[Dimension], samples: int, seed: int, kind: str = "lhs") -> np.ndarray:
    """Unit coordinates (points, dims) in [0, 1]."""
    if kind not in DESIGNS:
        raise SweepError(f"--design {kind!r}: valid: {', '.join(DESIGNS)}")
    if samples < 1:
        raise SweepError(f"--samples must be >= 1, got {samples}")
    d = len(dims)
    if d == 0:
        return np.full((samples if kind == "lhs" else 1, 0), 0.5)
    if kind == "grid":
        axes = [dim.spec.grid(samples) for dim in dims]
        n = math.prod(len(a) for a in axes)
        if n > MAX_RUNS:
            raise SweepError(f"the grid has {n:,} points, more than {MAX_RUNS:,}")
        mesh = np.meshgrid(*axes, indexing="ij")
        return np.column_stack([m.ravel() for m in mesh])
    from scipy.stats import qmc
    return qmc.LatinHypercube(d=d, seed=np.random.default_rng(seed)).random(samples)


def _plain(v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    return float(v)


def run_id(scenario: str, overrides: dict, seed: int, sample: int) -> str:
    key = json.dumps({"scenario": scenario, "overrides": {k: repr(_plain(v)) for k, v in sorted(overrides.items())},
                      "seed": seed, "sample": sample}, sort_keys=True)
    return hashlib.sha256(key.encode()).hexdigest()[:16]


@dataclass
class Task:
    run_id: str
    scenario: str
    sample: int
    seed: int
    overrides: dict
    label: str = ""
    level: float = math.nan      # the largest rel: spread of the run's SPECs (NaN: none)
    vary: str = ""
    info: dict = field(default_factory=dict)   # true values of the varied names (relative errors)


def tasks(scenarios: list[str], vary: list[str], samples: int, seed: int, kind: str = "lhs",
          label: str = "") -> list[Task]:
    """Every run of the sweep (scenario-major; scenarios with the same dimensions get the same points)."""
    out, ids = [], set()
    for sc in scenarios:
        dims = parse_vary(vary, sc)
        pts = design(dims, samples, seed, kind)
        rels = [d.spec.a for d in dims if d.spec.kind == "rel"]
        level = max(rels) if rels else math.nan
        text = "; ".join(dict.fromkeys(f"{d.pattern}={d.spec.text}" for d in dims))
        for i, u in enumerate(pts):
            ov = {}
            for dim, uj in zip(dims, u):
                for n in dim.names:
                    ov[n] = _plain(dim.spec.sample(float(uj), _true(sc, n)))
            if any(n.startswith("noise.") for n in ov) and "noise.seed" not in ov:
                ov["noise.seed"] = float(1000 * seed + i)          # each run its own noise, reproducible
            rid = run_id(sc, ov, seed, i)
            if rid in ids:
                continue
            ids.add(rid)
            out.append(Task(rid, sc, i, seed, ov, label, level, text, {n: _true(sc, n) for n in ov}))
        if len(out) > MAX_RUNS:
            raise SweepError(f"more than {MAX_RUNS:,} runs")
    return out


# --------------------------------------------------------------------------- one run (on a worker)

@functools.lru_cache(maxsize=8)
def _base(scenario: str):
    from .scenarios import load_scenario
    return load_scenario(scenario)


@functools.lru_cache(maxsize=8)
def _interfaces(ssp_key: str, ssp_file: str) -> dict:
    """{component: {parameter: (type, unit)}} of the archive's FMUs (read once per process)."""
    import zipfile
    from io import BytesIO
    from lxml import etree
    out = {}
    with zipfile.ZipFile(ssp_file) as z:
        for name in z.namelist():
            if not name.endswith(".fmu"):
                continue
            with zipfile.ZipFile(BytesIO(z.read(name))) as fz:
                root = etree.fromstring(fz.read("modelDescription.xml"),
                                        etree.XMLParser(resolve_entities=False, no_network=True))
            params = {}
            for sv in root.iter("ScalarVariable"):
                if sv.get("causality") == "parameter":
                    typ = next((c.tag for c in sv if c.tag in ("Real", "Integer", "Boolean", "Enumeration")), None)
                    typ = "Integer" if typ == "Enumeration" else typ     # set as the Integer it is (SSP)
                    unit = next((c.get("unit") for c in sv if c.tag == "Real"), None)
                    params[sv.get("name")] = (typ, unit)
            out[Path(name).stem] = params
    return out


def _local_ssp(key: str, data) -> str:
    """The archive on this machine: the client's path when it exists here, else a copy from ``data``."""
    if isinstance(data, str) and Path(data).is_file():
        return data
    import tempfile
    path = Path(tempfile.gettempdir()) / f"rnsfmu-sweep-{os.getuid() if hasattr(os, 'getuid') else 0}" / f"{key}.ssp"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return str(path)


def parameter_sets(scenario, base, interfaces: dict, ids: dict) -> dict[str, bytes]:
    """{component: .ssv bytes} of the FMU parameters whose values in ``scenario`` differ from ``base``."""
    from .ssp import sspxml
    new, old = scenario.fmu_values(), base.fmu_values()
    comp_of = {"plant": "plant", "controller": "controller", "reference": None}
    out = {}
    for key, values in new.items():
        comp = comp_of.get(key) or next((c for c in ids if c not in ("plant", "controller")), key)
        fmu = interfaces[ids[comp]]
        params = []
        for name, v in values.items():
            if old[key].get(name) == v:
                continue
            typ, unit = fmu[name]
            params.append(sspxml.Parameter(name, typ, bool(v) if typ == "Boolean" else
                                           int(round(v)) if typ == "Integer" else float(v), unit or None))
        if params:
            out[comp] = sspxml.ssv_bytes(sspxml.ParameterSet(f"{scenario.name}-sweep", params,
                                                             f"{comp} parameters of one sweep run"))
    return out


def _qd_peak(columns, data) -> float:
    idx = [i for i, c in enumerate(columns) if c.startswith("plant.theta_dot[")]
    if not idx or len(data) == 0:
        return math.nan
    qd = np.linalg.norm(np.asarray(data)[:, idx], axis=1)
    return math.inf if not np.all(np.isfinite(qd)) else float(np.max(qd))


def _first_fmu_line(exc) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    fmu = [ln for ln in lines[1:] if ln.startswith("[fmi2")]
    return " | ".join(lines[:1] + fmu[:1])[:500]


def run_task(task: Task, ssp_key: str, ssp_data, ids: dict) -> dict:
    """One run -> its row (never raises). ``ssp_data``: the archive's path or bytes; ``ids``: component -> FMU id."""
    from . import engines
    from .scenarios import ScenarioError, load_scenario
    from .ssp import SSPError, simulate
    from .ssp.runner import SSPRunError
    row = {"run_id": task.run_id, "scenario": task.scenario, "law": None, "sample": task.sample,
           "seed": task.seed, "label": task.label, "level": task.level, "vary": task.vary,
           "varied": ",".join(task.overrides)}
    for n, v in task.overrides.items():
        row[n] = v
        true = task.info.get(n)
        if n.startswith("model.") and true:
            row[f"err:{n}"] = float(v) / true - 1.0
    errs = [row[k] for k in row if k.startswith("err:")]
    row["model_error_rms"] = float(np.sqrt(np.mean(np.square(errs)))) if errs else 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    status, message = "ok", ""
    try:
        base = _base(task.scenario)
        row["law"] = base.controller
        noise = {k: v for k, v in task.overrides.items() if k.startswith("noise.")}
        s = load_scenario(task.scenario, **{k: v for k, v in task.overrides.items() if k not in noise})
        path = _local_ssp(ssp_key, ssp_data)
        sets = parameter_sets(s, base, _interfaces(ssp_key, path), ids)
        if noise:
            from .ssp import sspxml
            fmu = _interfaces(ssp_key, path)[ids["sensor"]]
            sets["sensor"] = sspxml.ssv_bytes(sspxml.ParameterSet(f"{s.name}-noise", [
                sspxml.Parameter(k, fmu[k][0], float(v), fmu[k][1] or None) for k, v in noise.items()]))
        raw = simulate(path, algorithm="jacobi" if s.delay else "gauss-seidel", step=s.sampling_period,
                       stop=s.stop_time, parameter_sets=sets)
        table = engines.to_table(raw, s)
        m = engines.metrics(table, s)
        row.update({k: float(v) for k, v in m.items()})
        peak = _qd_peak(raw.columns, raw.data)
        if not (peak <= DIVERGE_QD) or not all(math.isfinite(v) for v in m.values() if not
                                               isinstance(v, bool) and v is not None and not math.isnan(v)):
            status, message = "diverged", f"max |theta_dot| = {peak:.4g} rad/s (> {DIVERGE_QD:g}) or not finite"
    except ScenarioError as exc:
        status, message = "invalid", str(exc).splitlines()[0][:500]
    except SSPRunError as exc:
        p = exc.partial
        peak = _qd_peak(p.columns, p.data) if p is not None else math.nan
        row["t_fail"] = float(exc.time) if exc.time is not None else math.nan
        if peak > DIVERGE_QD:
            status, message = "diverged", (f"max |theta_dot| = {peak:.4g} rad/s before: " + _first_fmu_line(exc))[:500]
        else:
            status, message = "fmi_error", _first_fmu_line(exc)
    except SSPError as exc:
        status, message = "fmi_error", str(exc).splitlines()[0][:500]
    except Exception as exc:  # noqa: BLE001 - a run's failure is recorded, never stops the sweep
        status, message = "error", f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:500]
    row["status"], row["message"] = status, message
    row["ssp"] = ssp_key
    row["run_seconds"] = time.perf_counter() - t0
    row["run_cpu_seconds"] = time.process_time() - c0
    row["worker"] = f"{os.uname().nodename if hasattr(os, 'uname') else ''}:{os.getpid()}"
    return row


# --------------------------------------------------------------------------- the table

def read_rows(out_dir) -> list[dict]:
    """The rows of DIR/runs.jsonl (a torn last line of an interrupted sweep is dropped), one per run_id."""
    path = Path(out_dir) / TABLE
    rows, seen = [], set()
    if not path.is_file():
        return rows
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict) and row.get("run_id") and row["run_id"] not in seen:
                seen.add(row["run_id"])
                rows.append(row)
    return rows


def _repair(path: Path) -> None:
    """Drop a torn last line (a sweep killed mid-write) so appended rows start on their own line."""
    if not path.is_file() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as f:
        data = f.read()
        if data.endswith(b"\n"):
            return
        cut = data.rfind(b"\n") + 1
        f.truncate(cut)


_FIRST = ["run_id", "scenario", "law", "label", "level", "sample", "seed", "status", "message", "vary", "varied",
          "model_error_rms"]


def write_csv(out_dir) -> Path:
    """DIR/runs.csv from DIR/runs.jsonl (atomically replaced): one row per run, the union of the columns."""
    import csv
    rows = read_rows(out_dir)
    cols = list(_FIRST)
    for r in rows:
        cols += [k for k in r if k not in cols]
    path = Path(out_dir) / CSV
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    os.replace(tmp, path)
    return path


class _Writer:
    def __init__(self, out_dir):
        self.path = Path(out_dir) / TABLE
        _repair(self.path)
        self.f = open(self.path, "a", encoding="utf-8")

    def write(self, row: dict) -> None:
        self.f.write(json.dumps(row, allow_nan=True) + "\n")
        self.f.flush()
        os.fsync(self.f.fileno())

    def close(self):
        self.f.close()


# --------------------------------------------------------------------------- the sweep (client)

def prepare_ssps(scenarios: list[str], build=None, no_build: bool = False,
                 copy_to=None, noisy=()) -> dict[str, tuple[str, str, dict]]:
    """scenario -> (key, .ssp path, component -> FMU id): FMUs built (``no_build``: those in the build folder as
    they are) and archives packed once, here; ``copy_to``: the archives copied to ``copy_to/ssp/SCENARIO-KEY.ssp``
    (KEY: the archive's hash), the files the runs read."""
    from . import engines
    from .progress import say
    from .scenarios import load_scenario
    out = {}
    for sc in scenarios:
        s = load_scenario(sc)
        root = engines.build_dir(build)
        if no_build:
            from .ssp import SSPError
            try:
                ssp = engines.pack(s, root / "fmus", root / "ssp")
            except SSPError as exc:
                raise SweepError(f"--no-build: {exc}") from None
        else:
            ssp, _ = engines.prepare(s, out_dir=root, fmu_dir=root / "fmus", say=say)
        if sc in noisy:                 # the system with the sensor (rnsfmu.sensor_system)
            from .sensor_system import build_noisy_ssp, build_sensor_fmu
            if not no_build:
                build_sensor_fmu(root / "fmus", len(s.theta0))
            ssp = build_noisy_ssp(s, root / "fmus", root / "ssp" / "sensor")
        data = Path(ssp).read_bytes()
        key = hashlib.sha256(data).hexdigest()[:20]
        if copy_to is not None:         # the sweep's own copy: a later repack of the build folder changes nothing
            mine = Path(copy_to) / "ssp" / f"{sc}-{key}.ssp"
            if not mine.is_file():
                mine.parent.mkdir(parents=True, exist_ok=True)
                tmp = mine.with_suffix(f".{os.getpid()}.tmp")
                tmp.write_bytes(data)
                os.replace(tmp, mine)
            ssp = mine
        out[sc] = (key, str(ssp), _component_ids(ssp))
    return out


def _component_ids(ssp) -> dict:
    import zipfile
    from lxml import etree
    from .ssp.sspxml import NS, SSD_NAME
    with zipfile.ZipFile(ssp) as z:
        root = etree.fromstring(z.read(SSD_NAME), etree.XMLParser(resolve_entities=False, no_network=True))
    return {c.get("name"): Path(c.get("source")).stem for c in root.iterfind(".//ssd:Component", NS)}


def _client(scheduler, workers):
    from dask.distributed import Client, LocalCluster
    if scheduler:
        return Client(scheduler), None
    import warnings
    import dask
    # no statistical profiler in the workers (a thread sampling every 10 ms: CPU the runs would share); the
    # nannies hand this config to the worker processes
    with warnings.catch_warnings(), dask.config.set({"distributed.worker.profile.enabled": False}):
        warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")   # no dashboard; its HTTP server
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,  # moves off a busy 8787
                               dashboard_address=None, silence_logs=40)
    return Client(cluster), cluster


def sweep(scenarios: list[str], vary: list[str], out_dir, samples: int = 10, seed: int = 0, kind: str = "lhs",
          scheduler: str | None = None, workers: int = 2, label: str = "", build=None, progress: bool = True,
          say=None, limit: int | None = None, no_build: bool = False) -> dict:
    """Run the sweep into ``out_dir`` (resuming it); the summary {runs, done_before, new, statuses, wall, ...}.
    ``limit``: stop after that many new rows (for tests of the resume)."""
    from .progress import Progress
    say = say or (lambda text: None)
    if not scenarios:
        raise SweepError("name at least one SCENARIO")
    if workers < 1:
        raise SweepError(f"--workers must be >= 1, got {workers}")
    todo_all = tasks(scenarios, vary, samples, seed, kind, label)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    done = {r["run_id"] for r in read_rows(out_dir)}
    todo = [t for t in todo_all if t.run_id not in done]
    summary = {"scenarios": scenarios, "vary": vary, "samples": samples, "seed": seed, "design": kind,
               "label": label, "runs": len(todo_all), "done_before": len(todo_all) - len(todo), "new": 0,
               "workers": workers if not scheduler else None, "scheduler": scheduler, "statuses": {}}
    if not todo:
        say(f"{out_dir}: all {len(todo_all)} runs already done")
        write_csv(out_dir)
        return summary
    lock = _lock(out_dir)
    try:
        return _run(todo, out_dir, summary, scheduler, workers, build, no_build, progress, say, limit)
    finally:
        lock.close()


def _lock(out_dir: Path):
    """An exclusive lock on DIR/.lock for the life of the sweep: two sweeps never append to one table."""
    f = open(out_dir / ".lock", "a")
    try:
        import fcntl
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except ImportError:         # not POSIX: no lock
        pass
    except OSError:
        f.close()
        raise SweepError(f"{out_dir}: another sweep is writing this folder; wait for it or use another --out") from None
    return f


def _run(todo, out_dir, summary, scheduler, workers, build, no_build, progress, say, limit) -> dict:
    from .progress import Progress
    ssps = prepare_ssps(sorted({t.scenario for t in todo}), build, no_build, copy_to=out_dir,
                        noisy={t.scenario for t in todo if any(k.startswith("noise.") for k in t.overrides)})
    writer = _Writer(out_dir)
    client = cluster = None
    futures = []
    t_wall = None
    try:
        client, cluster = _client(scheduler, workers)
        if scheduler:
            summary["workers"] = len(client.scheduler_info().get("workers", {}))
        from dask.distributed import as_completed
        data = ({sc: client.scatter(Path(p).read_bytes(), broadcast=True) for sc, (k, p, ids) in ssps.items()}
                if scheduler else {})
        t_wall = time.perf_counter()
        for t in todo:
            key, path, ids = ssps[t.scenario]
            futures.append(client.submit(run_task, t, key, data[t.scenario] if scheduler else path, ids,
                                         key=f"rnsfmu-run-{t.run_id}", pure=False))
        n = 0
        run_seconds = []
        summary["_run_seconds"] = run_seconds
        with Progress(len(todo), label="sweep", enabled=progress, delay=0.0, unit="run") as bar:
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                except Exception as exc:  # noqa: BLE001 - a lost worker etc.: recorded for that run
                    t = next(x for x in todo if f"rnsfmu-run-{x.run_id}" == fut.key)
                    row = {"run_id": t.run_id, "scenario": t.scenario, "sample": t.sample, "seed": t.seed,
                           "label": t.label, "level": t.level, "vary": t.vary, **t.overrides, "status": "error",
                           "message": f"{type(exc).__name__}: {exc}"[:500]}
                writer.write(row)
                n += 1
                if isinstance(row.get("run_seconds"), float):
                    run_seconds.append((row["run_seconds"], row["run_cpu_seconds"]))
                summary["statuses"][row["status"]] = summary["statuses"].get(row["status"], 0) + 1
                bar.update(n)
                if limit is not None and n >= limit:
                    break
        summary["new"] = n
    except (KeyboardInterrupt, SystemExit):
        summary["interrupted"] = True
        say("interrupted: the finished runs are in the table; rerun the same command to go on")
    finally:
        wall = time.perf_counter() - t_wall if t_wall is not None else 0.0
        writer.close()
        if client is not None:
            try:
                client.cancel(futures)
            except Exception:  # noqa: BLE001
                pass
            client.close()
        if cluster is not None:
            cluster.close()
        write_csv(out_dir)
    summary["new"] = summary.get("new") or sum(summary["statuses"].values())
    summary["wall_seconds"] = wall
    summary["runs_per_second"] = summary["new"] / wall if wall > 0 else math.nan
    secs = summary.pop("_run_seconds", [])
    summary["mean_run_seconds"] = float(np.mean([a for a, _ in secs])) if secs else math.nan    # inside the workers
    summary["mean_run_cpu_seconds"] = float(np.mean([b for _, b in secs])) if secs else math.nan
    with open(out_dir / SUMMARIES, "a", encoding="utf-8") as f:
        f.write(json.dumps({**summary, "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}) + "\n")
    return summary


def bare_run_seconds(scenario: str, build=None, repeat: int = 3, no_build: bool = False) -> tuple[float, float]:
    """The median (wall, CPU) time of one plain run (simulate the scenario's .ssp, its table and figures) here."""
    from . import engines
    from .scenarios import load_scenario
    from .ssp import simulate
    s = load_scenario(scenario)
    key, path, ids = prepare_ssps([scenario], build, no_build)[scenario]
    times = []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        raw = simulate(path, algorithm="jacobi" if s.delay else "gauss-seidel")
        engines.metrics(engines.to_table(raw, s), s)
        times.append((time.perf_counter() - t0, time.process_time() - c0))
    return float(np.median([a for a, _ in times])), float(np.median([b for _, b in times]))


# --------------------------------------------------------------------------- CLI

def add_arguments(p) -> None:
    p.add_argument("scenarios", nargs="+", metavar="SCENARIO")
    p.add_argument("--vary", action="append", default=[], metavar="NAME=SPEC",
                   help=f"a parameter and its spread (repeatable). SPEC: {SPEC_HELP}; NAME a glob "
                        f"(link*.mass), {{a,b}} ties names to one sample (link*.{{iyy,izz}}); an arm parameter is "
                        f"the controller's model (the plant keeps the true value)")
    p.add_argument("--samples", type=int, default=10, metavar="N",
                   help="Latin hypercube points (lhs) or points across each range (grid); default 10")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the design (default 0)")
    p.add_argument("--design", choices=DESIGNS, default="lhs", help="Latin hypercube (default) or full grid")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (tcp://host:8786); default: a "
                                                          "LocalCluster on this machine")
    p.add_argument("--workers", type=int, default=2, metavar="K", help="LocalCluster worker processes (default 2)")
    p.add_argument("--label", default="", help="a name for this sweep's rows (sweep-report groups by it)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the sweep's folder (resumed if it exists)")
    p.add_argument("--build-dir", type=Path, metavar="DIR", help="where the FMUs are built (see rnsfmu build)")
    p.add_argument("--no-build", action="store_true",
                   help="use the FMUs in the build folder as they are (no rebuild check); pack the .ssp only")
    p.add_argument("--bench", action="store_true",
                   help="also time one plain run of the first scenario here and print the per-run overhead")


def cmd_sweep(args) -> int:
    from .progress import say
    try:
        bare = bare_run_seconds(args.scenarios[0], args.build_dir, no_build=args.no_build) if args.bench else None
        s = sweep(args.scenarios, args.vary, args.out, args.samples, args.seed, args.design, args.scheduler,
                  args.workers, args.label, args.build_dir, progress=True, say=say, no_build=args.no_build)
    except SweepError as exc:
        print(f"rnsfmu sweep: {exc}", file=sys.stderr)
        return 2
    st = ", ".join(f"{k} {v}" for k, v in sorted(s["statuses"].items())) or "nothing new"
    print(f"{args.out}: {s['runs']} runs ({s['done_before']} done before, {s['new']} now: {st}); "
          f"{s['wall_seconds']:.1f} s on {s['workers']} workers, {s['runs_per_second']:.2f} runs/s")
    if bare is not None and s["new"]:
        wall, cpu = bare
        per_run = s["wall_seconds"] * (s["workers"] or 1) / s["new"]
        print(f"bench: one plain run here (median of 3): {wall:.3f} s wall, {cpu:.3f} s CPU. In the sweep, per run: "
              f"{per_run:.3f} s wall x workers ({100 * (per_run / wall - 1):+.1f} %), {s['mean_run_seconds']:.3f} s wall "
              f"inside a worker ({100 * (s['mean_run_seconds'] / wall - 1):+.1f} %), {s['mean_run_cpu_seconds']:.3f} s "
              f"CPU inside a worker ({100 * (s['mean_run_cpu_seconds'] / cpu - 1):+.1f} %); {s['runs_per_second']:.2f} "
              f"runs/s = {s['runs_per_second'] * wall:.2f}x one plain run after another")
    print(f"table: {Path(args.out) / CSV}")
    return 0 if not s.get("interrupted") else 130
