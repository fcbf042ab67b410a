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

import csv
import fnmatch
import functools
import hashlib
import io
import json
import logging
import math
import os
import re
import signal
import socket
import sys
import tempfile
import threading
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import engines
from .family import family_of
from .progress import Progress, say
from .scenarios import ScenarioError, load_scenario
from .settable import settable
from .ssp import SSPError, read_archive, simulate, sspxml
from .ssp.runner import SSPRunError

DIVERGE_QD = 100.0          # rad/s: a recorded |theta_dot| above this (or non-finite) = the run diverged
TABLE = "runs.jsonl"
CSV = "runs.csv"
SUMMARIES = "sweeps.jsonl"
DESIGNS = ("lhs", "grid")
MAX_RUNS = 200_000
MAX_SEED = 2**32 - 1        # --seed: 0 .. MAX_SEED (noise.seed = 1000 seed + sample stays an exact double)
FOLDER_ID = ".sweep-id"     # DIR's identity: every row it writes carries it (``sweep_folder``)
LOCK = ".lock"
WORKER_LOG = "workers.log"  # what the LocalCluster's worker processes print (stderr)
SCHEDULER_TIMEOUT = 5.0     # s: --scheduler that does not answer within this fails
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
    try:
        rows = settable(scenario)
    except ScenarioError as exc:
        raise SweepError(str(exc)) from None
    values = {}
    for r in rows:
        if r.name in _NOT_SWEPT or not r.cli:
            continue
        try:
            v = float(r.default)
        except (TypeError, ValueError):
            v = {"True": True, "False": False, "true": True, "false": False}.get(r.default)
        values[r.name] = v
    arm = tuple(n[len("model."):] for n in values if n.startswith("model."))
    # the noise of the family's sensor (planar: rnsfmu.families.planar.sensor): 0 = no noise
    values.update({n: 0.0 for n in family_of(load_scenario(scenario)).noise_names})
    return values, arm


def _is_switch(scenario: str, name: str) -> bool:
    """True when ``name`` is an on/off setting of the scenario (``delay``): its default is true or false."""
    values, _ = _valid(scenario)
    plain = name.split(".", 1)[1] if name.startswith(("plant.", "controller.")) else name
    return isinstance(values.get(name, values.get(plain)), bool)


def _true(scenario: str, name: str):
    """The scenario's value of an override name (plant./controller. prefixes read the plain name's row); a
    switch's true/false as 1.0/0.0."""
    values, _ = _valid(scenario)
    if name in values:
        v = values[name]
        return float(v) if isinstance(v, bool) else v
    if name.startswith("plant."):
        v = values.get(name[len("plant."):])
        return float(v) if isinstance(v, bool) else v
    if name.startswith("controller."):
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
                flags = [v for v in spec.values if isinstance(v, bool)]
                if flags and not _is_switch(scenario, n):
                    raise SweepError(f"--vary {pattern}={text}: {n} is a number ({_true(scenario, n)!r} in "
                                     f"{scenario}), not true/false")
                if _is_switch(scenario, n) and (spec.kind not in ("list", "value") or
                                               any(v not in (0.0, 1.0) for v in spec.values)):
                    raise SweepError(f"--vary {pattern}={text}: {n} is a switch: give true/false (or 1/0)")
            dims.append(Dimension(g, spec, pattern))
    return dims


# --------------------------------------------------------------------------- the design

def points(dims: list[Dimension], samples: int, kind: str = "lhs") -> int:
    """How many points ``design`` gives (computed, nothing allocated)."""
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise SweepError(f"--samples must be an integer >= 1, got {samples!r}")
    if kind != "grid":
        return int(samples) if dims else (int(samples) if kind == "lhs" else 1)
    return math.prod(len(d.spec.values) if d.spec.kind in ("list", "value") else int(samples) for d in dims)


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= MAX_SEED:
        raise SweepError(f"--seed must be an integer in 0..{MAX_SEED}, got {seed!r}")
    return int(seed)


def design(dims: list[Dimension], samples: int, seed: int, kind: str = "lhs") -> np.ndarray:
    """Unit coordinates (points, dims) in [0, 1]."""
    if kind not in DESIGNS:
        raise SweepError(f"--design {kind!r}: valid: {', '.join(DESIGNS)}")
    n = points(dims, samples, kind)             # the bound first: nothing is allocated for a refused design
    if n > MAX_RUNS:
        raise SweepError(f"the design has {n:,} points, more than {MAX_RUNS:,} (--samples {samples}, --design {kind})")
    d = len(dims)
    if d == 0:
        return np.full((samples if kind == "lhs" else 1, 0), 0.5)
    if kind == "grid":
        axes = [dim.spec.grid(samples) for dim in dims]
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
    """Every run of the sweep (scenario-major; scenarios with the same dimensions get the same points). The run
    count is bounded (``MAX_RUNS``) before any design is drawn."""
    check_seed(seed)
    if kind not in DESIGNS:
        raise SweepError(f"--design {kind!r}: valid: {', '.join(DESIGNS)}")
    all_dims = [parse_vary(vary, sc) for sc in scenarios]
    total = sum(points(dims, samples, kind) for dims in all_dims)
    if total > MAX_RUNS:
        raise SweepError(f"{total:,} runs ({len(scenarios)} scenarios x the design's points at --samples {samples}), "
                         f"more than {MAX_RUNS:,}: use fewer samples or split the sweep")
    out, ids = [], set()
    for sc, dims in zip(scenarios, all_dims):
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
    return load_scenario(scenario)


@functools.lru_cache(maxsize=8)
def _interfaces(ssp_key: str, ssp_file: str) -> dict:
    """{component: {parameter: (type, unit)}} of the archive's FMUs (read once per process, ``ssp.read_archive``)."""
    return read_archive(ssp_file).parameters()


def _local_ssp(key: str, data) -> str:
    """The archive on this machine: the client's path when it exists here, else a copy from ``data``."""
    if isinstance(data, str) and Path(data).is_file():
        return data
    path = Path(tempfile.gettempdir()) / f"rnsfmu-sweep-{os.getuid() if hasattr(os, 'getuid') else 0}" / f"{key}.ssp"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)
    return str(path)


def parameter_sets(scenario, base, interfaces: dict, ids: dict) -> dict[str, bytes]:
    """{component: .ssv bytes} of the FMU parameters whose values in ``scenario`` differ from ``base``."""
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

_FILES = (TABLE, CSV, SUMMARIES, LOCK, FOLDER_ID, WORKER_LOG)       # the regular files a sweep writes in DIR
_DIRS = ("ssp",)
_TEXT_KEYS = ("label", "law", "status", "message", "vary", "varied", "sweep_folder")
_RUN_ID = re.compile(r"[0-9A-Za-z_.:-]{1,64}")


def check_folder(out_dir, create: bool = False) -> Path:
    """DIR as a sweep writes it: a folder (made when ``create``) whose table, CSV, summaries, lock, id and ``ssp/``
    are neither symbolic links nor another kind of file, so nothing is written through them outside DIR."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SweepError(f"--out {out_dir} is not a folder")
    for name in _FILES + _DIRS:
        p = out_dir / name
        if p.is_symlink():
            raise SweepError(f"{p} is a symbolic link: a sweep writes only inside its folder; remove the link or "
                             f"use another --out")
        if p.exists() and not (p.is_dir() if name in _DIRS else p.is_file()):
            raise SweepError(f"{p} is not a {'folder' if name in _DIRS else 'regular file'}; remove it or use "
                             f"another --out")
    if create:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SweepError(f"--out {out_dir}: {exc.strerror or exc}") from None
    return out_dir


def _open_append(path: Path):
    """``path`` opened to append text, never through a symbolic link (O_NOFOLLOW)."""
    flags = os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags, 0o644)
    except OSError as exc:
        raise SweepError(f"{path}: {exc.strerror or exc} (a sweep writes no file through a link)") from None
    return os.fdopen(fd, "a", encoding="utf-8")


def _replace(path: Path, data: bytes) -> None:
    """Write ``path`` atomically: a fresh temporary file beside it (O_EXCL: never an existing name or link),
    renamed over it (a link at ``path`` is replaced, not followed)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        mask = os.umask(0o22)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)                # as open() would have made it (mkstemp: 0600)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@dataclass
class Table:
    """What DIR/runs.jsonl holds: its rows (one per run_id, in order), and how its end was cut."""
    path: Path
    rows: list
    torn: bytes = b""           # a last line cut in the middle (not a row): dropped, its run is redone
    unterminated: bool = False  # the last line is a whole row without its newline: kept, the newline added
    size: int = 0


def _row(raw: bytes, where: str) -> dict:
    """One line of the table -> its row, or a SweepError saying what is wrong with it."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SweepError(f"{where}: not UTF-8 (byte {exc.start})") from None
    try:
        row = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        raise SweepError(f"{where}: not a JSON row") from None
    if not isinstance(row, dict):
        raise SweepError(f"{where}: a JSON {type(row).__name__}, not a row (object)")
    rid = row.get("run_id")
    if not isinstance(rid, str) or not _RUN_ID.fullmatch(rid):
        raise SweepError(f"{where}: run_id {_short(rid)} is not a run id (a string of letters and digits)")
    if not isinstance(row.get("scenario"), str):
        raise SweepError(f"{where}: scenario {_short(row.get('scenario'))} is not a name")
    for k in _TEXT_KEYS:
        if row.get(k) is not None and not isinstance(row[k], str):
            raise SweepError(f"{where}: {k} {_short(row[k])} is not a string")
    return row


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def scan(out_dir) -> Table:
    """DIR/runs.jsonl read strictly: every line a row of its own (UTF-8, a JSON object, a string run_id) except a
    last line without its newline, which a killed sweep leaves: kept when it is a whole row, else reported as torn
    (``Table.torn``). Any other bad line is a SweepError naming it (the file is left as it is)."""
    path = Path(out_dir) / TABLE
    if not path.is_file():
        return Table(path, [])
    data = path.read_bytes()
    lines = data.split(b"\n")
    last = lines.pop()                              # b"" when the file ends with its newline
    rows, seen = [], set()
    hint = "; nothing was written: mend or remove that line, or use another --out"

    def keep(row):
        if row["run_id"] not in seen:
            seen.add(row["run_id"])
            rows.append(row)
    for k, raw in enumerate(lines, 1):
        if raw.strip():
            try:
                keep(_row(raw, f"{path} line {k}"))
            except SweepError as exc:
                raise SweepError(f"{exc}{hint}") from None
    table = Table(path, rows, size=len(data))
    if last.strip():
        try:
            row = _row(last, f"{path} line {len(lines) + 1}")
        except SweepError as exc:
            if "not a JSON row" not in str(exc) and "not UTF-8" not in str(exc):
                raise SweepError(f"{exc}{hint}") from None
            table.torn = last                       # cut in the middle of a write
        else:
            keep(row)
            table.unterminated = True
    elif last:
        table.torn = last                           # blanks after the last newline
    return table


def _folder_id(out_dir) -> str | None:
    p = Path(out_dir) / FOLDER_ID
    if not p.is_file() or p.is_symlink():
        return None
    text = p.read_text(encoding="utf-8", errors="replace").strip()
    if not re.fullmatch(r"[0-9a-f]{32}", text):
        raise SweepError(f"{p}: {_short(text)} is not a sweep folder id; remove the file only if every row of "
                         f"{TABLE} is this folder's")
    return text


def _foreign(table: Table, fid: str | None, summaries: bool) -> str | None:
    """Why the table's rows are not all this folder's (None: they are). ``fid``: DIR's id; ``summaries``: DIR has
    sweeps.jsonl (a folder swept before folder ids existed has it, and rows without ``sweep_folder``)."""
    ids = {r.get("sweep_folder") for r in table.rows}
    if fid is not None:
        other = ids - {fid}
        if not other:
            return None
        n = sum(r.get("sweep_folder") != fid for r in table.rows)
        name = next(iter(sorted(other, key=str)))
        return (f"{table.path}: {n} of its {len(table.rows)} rows come from another sweep folder (sweep_folder "
                f"{name or 'missing'}, this folder's is {fid})")
    if not table.rows or (ids == {None} and summaries):
        return None
    return (f"{table.path}: {len(table.rows)} rows but the folder has no {FOLDER_ID}: the table of another sweep "
            f"folder")


def read_rows(out_dir) -> list[dict]:
    """The rows of DIR/runs.jsonl, one per run_id (a torn last line of an interrupted sweep is left out); a damaged
    table or rows of another sweep folder are a SweepError (one line)."""
    out_dir = Path(out_dir)
    table = scan(out_dir)
    ids = {r.get("sweep_folder") for r in table.rows}
    fid = _folder_id(out_dir)
    if fid is None and len(ids - {None}) == 1 and None not in ids:
        fid = next(iter(ids))                      # a table copied on its own (to report it): one folder's rows
    why = _foreign(table, fid, (out_dir / SUMMARIES).is_file() or fid is None)
    if why:
        raise SweepError(f"{why}: not merged; keep each sweep's table in its own folder")
    return table.rows


def _own_table(out_dir: Path, say) -> tuple[str, Table]:
    """(DIR's id, its table) for a sweep that writes DIR (locked): the id made for a new folder, and given to the
    rows of a folder swept before ids existed; a torn last line dropped and said, a missing last newline added."""
    table = scan(out_dir)
    fid = _folder_id(out_dir)
    why = _foreign(table, fid, (out_dir / SUMMARIES).is_file())
    if why:
        raise SweepError(f"{why}: not merged into {CSV}; move those rows to their own folder or use another --out")
    if fid is None:
        import secrets
        fid = secrets.token_hex(16)
        if table.rows:                              # before folder ids: every row is this folder's
            say(f"{out_dir}: {len(table.rows)} rows of a sweep before folder ids, marked as this folder's "
                f"(sweep_folder {fid})")
            for r in table.rows:
                r["sweep_folder"] = fid
            _replace(table.path, b"".join(json.dumps(r, allow_nan=True).encode() + b"\n" for r in table.rows))
            table = scan(out_dir)
        _replace(out_dir / FOLDER_ID, (fid + "\n").encode())
    if table.torn or table.unterminated:
        with open(table.path, "rb+") as f:          # DIR/runs.jsonl is a regular file here (check_folder)
            if table.torn:
                say(f"{table.path}: its last line was cut mid-write ({len(table.torn)} bytes, not a row): dropped, "
                    f"that run is redone")
                f.truncate(table.size - len(table.torn))
            else:
                f.seek(0, os.SEEK_END)
                f.write(b"\n")
    return fid, table


_FIRST = ["run_id", "scenario", "law", "label", "level", "sample", "seed", "status", "message", "vary", "varied",
          "model_error_rms"]


def write_csv(out_dir) -> Path:
    """DIR/runs.csv from DIR/runs.jsonl (atomically replaced): one row per run, the union of the columns."""
    rows = read_rows(out_dir)
    cols = list(_FIRST)
    for r in rows:
        cols += [k for k in r if k not in cols]
    path = Path(out_dir) / CSV
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    _replace(path, buf.getvalue().encode("utf-8"))
    return path


class _Writer:
    def __init__(self, out_dir, folder: str):
        self.path = Path(out_dir) / TABLE
        self.folder = folder
        self.f = _open_append(self.path)

    def write(self, row: dict) -> None:
        self.f.write(json.dumps({**row, "sweep_folder": self.folder}, allow_nan=True) + "\n")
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
    out = {}
    for sc in scenarios:
        s = load_scenario(sc)
        root = engines.build_dir(build)
        if no_build:
            try:
                ssp = engines.pack(s, root / "fmus", root / "ssp")
            except SSPError as exc:
                raise SweepError(f"--no-build: {exc}") from None
        else:
            ssp, _ = engines.prepare(s, out_dir=root, fmu_dir=root / "fmus", say=say)
        if sc in noisy:                 # the system with the family's sensor (planar: rnsfmu.families.planar.sensor)
            ssp = family_of(s).noisy_ssp(s, root / "fmus", root / "ssp" / "sensor", build=not no_build)
        data = Path(ssp).read_bytes()
        key = hashlib.sha256(data).hexdigest()[:20]
        if copy_to is not None:         # the sweep's own copy: a later repack of the build folder changes nothing
            mine = Path(copy_to) / "ssp" / f"{sc}-{key}.ssp"
            if mine.is_symlink() or not mine.is_file() or hashlib.sha256(mine.read_bytes()).hexdigest()[:20] != key:
                check_folder(copy_to)           # DIR/ssp no link (checked before; again right before writing)
                mine.parent.mkdir(exist_ok=True)
                _replace(mine, data)            # a link or another file under that name is replaced, not followed
            ssp = mine
        out[sc] = (key, str(ssp), _component_ids(ssp))
    return out


def _component_ids(ssp) -> dict:
    """{component: its FMU's model identifier} of the archive (``ssp.read_archive``)."""
    return read_archive(ssp).component_models()


def check_scheduler(address: str) -> tuple[str, int | None]:
    """A --scheduler ADDRESS as Dask reads it (tcp://HOST:PORT, tls://...): (host, port), or a one-line SweepError
    before anything is built."""
    from distributed.comm.addressing import parse_address, parse_host_port
    bad = f"--scheduler {_short(address)}: not a scheduler address (tcp://HOST:PORT)"
    if not isinstance(address, str) or not address.strip() or len(address) > 300 or \
            any(c.isspace() or not c.isprintable() for c in address):
        raise SweepError(bad)
    try:
        scheme, loc = parse_address(address, strict=False)
        if scheme not in ("tcp", "tls"):
            raise ValueError(f"scheme {scheme!r}")
        host, port = parse_host_port(loc)
        port = int(port)
    except (ValueError, TypeError) as exc:
        raise SweepError(f"{bad}: {exc}") from None
    if not host or not 0 < port < 65536:
        raise SweepError(f"{bad}: host {host!r}, port {port}")
    return host, port


def _reach(address: str) -> None:
    """Fail fast when nothing listens at the scheduler's address (a plain TCP connect, SCHEDULER_TIMEOUT)."""
    host, port = check_scheduler(address)
    try:
        socket.create_connection((host, port), timeout=SCHEDULER_TIMEOUT).close()
    except OSError as exc:
        why = "no answer" if isinstance(exc, TimeoutError) else exc.strerror or str(exc) or type(exc).__name__
        raise SweepError(f"--scheduler {address}: cannot connect ({why}; is `dask scheduler` running there?)") \
            from None


@contextmanager
def _quiet_dask():
    """The client's Dask and tornado loggers at CRITICAL while the sweep runs: a worker or connection closing at the
    end (CommClosedError on a heartbeat) or after Ctrl-C is no error of the sweep's."""
    saved = {n: logging.getLogger(n).level for n in ("distributed", "tornado", "asyncio")}
    for n in saved:
        logging.getLogger(n).setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for n, level in saved.items():
            logging.getLogger(n).setLevel(level)


def _client(scheduler, workers, log: Path):
    """(Client, LocalCluster or None). The LocalCluster's worker processes are spawned with their stderr on
    ``log`` (DIR/workers.log; they keep it: whatever they print, e.g. a traceback of a process stopped by Ctrl-C
    while starting, goes there, not on the terminal), log at CRITICAL only, and then ignore SIGINT: Ctrl-C on the
    terminal reaches the whole process group, and only this client is to stop (it closes the cluster)."""
    from dask.distributed import Client, LocalCluster
    if scheduler:
        _reach(scheduler)
        try:
            return Client(scheduler, timeout=SCHEDULER_TIMEOUT), None
        except (OSError, ValueError, TimeoutError) as exc:
            raise SweepError(f"--scheduler {scheduler}: {one_line(exc)}") from None
    import dask
    from distributed.deploy.spec import SpecCluster
    cluster = None
    before = set(SpecCluster._instances)
    try:
        # no statistical profiler in the workers (a thread sampling every 10 ms: CPU the runs would share); the
        # nannies hand this config to the worker processes
        with _stderr_to(log), warnings.catch_warnings(), \
                dask.config.set({"distributed.worker.profile.enabled": False}):
            warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")  # no dashboard; its HTTP
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,  # server moves off 8787
                                   dashboard_address=None, silence_logs=logging.CRITICAL)
        client = Client(cluster)
        client.run(_ignore_sigint)
        return client, cluster
    except BaseException as exc:
        # a cluster that did not start (Ctrl-C, SIGTERM, no file descriptors ...): closed here, quietly, and
        # taken off Dask's list, so its exit handler does not try again with a traceback
        for c in (set(SpecCluster._instances) - before) | ({cluster} if cluster is not None else set()):
            try:
                c.close(timeout=5)
            except BaseException:  # noqa: BLE001 - half started: whatever closing it raises
                pass
            SpecCluster._instances.discard(c)
        if not isinstance(exc, (OSError, RuntimeError, TimeoutError)):     # e.g. ulimit -n
            raise
        nofile = getattr(exc, "errno", None) == 24 or "Too many open files" in str(exc) or _few_files()
        raise SweepError(f"could not start {workers} Dask workers here: {one_line(exc)}"
                         + (f" (too few file descriptors: raise `ulimit -n`, now {_few_files()})" if nofile else "")
                         + f"; the workers' messages: {log}") from None


@contextmanager
def dask_client(workers: int, log: Path):
    """A Dask Client on a LocalCluster of ``workers`` single-threaded worker processes, started and closed as
    ``rnsfmu sweep`` does (their messages in ``log``, Dask's own loggers quiet; SweepError when it cannot start):
    for a study layer that runs many independent runs (``families.spatial.realism``)."""
    with _quiet_dask():
        client, cluster = _client(None, workers, log)
        try:
            yield client
        finally:
            _close(client, cluster)


def _close(client, cluster) -> None:
    """Close the Client, then the LocalCluster (either may be None), quietly: a scheduler or workers gone already."""
    for c in (client, cluster):
        if c is not None:
            try:
                c.close(timeout=10)
            except Exception:  # noqa: BLE001 - closing a cluster whose workers are gone
                pass


def _few_files() -> int | None:
    """The soft limit of open files when it is low (< 256), else None."""
    try:
        import resource
        soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    except (ImportError, OSError, ValueError):
        return None
    return soft if 0 <= soft < 256 else None


def _ignore_sigint():
    """Run in each worker process (its event loop is its main thread): Ctrl-C is for the client."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def _stderr_to(path: Path):
    """File descriptor 2 on ``path`` (appended) while the block runs: processes spawned in it keep it."""
    with _open_append(path) as log:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(log.fileno(), 2)
            yield
        finally:
            try:
                sys.stderr.flush()
            except (OSError, ValueError):
                pass
            os.dup2(saved, 2)
            os.close(saved)


def one_line(exc) -> str:
    text = " | ".join(ln.strip() for ln in str(exc).splitlines() if ln.strip())
    return f"{type(exc).__name__}: {text}"[:300] if text else type(exc).__name__


class _Terminated(BaseException):
    """SIGTERM while a sweep runs: unwinds like Ctrl-C (the table kept, the cluster closed)."""


def check_options(scenarios, samples, seed, workers, scheduler=None) -> None:
    """The options a sweep refuses before it reads, builds or allocates anything (one line each)."""
    if not scenarios:
        raise SweepError("name at least one SCENARIO")
    check_seed(seed)
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise SweepError(f"--samples must be an integer >= 1, got {samples!r}")
    if samples > MAX_RUNS:
        raise SweepError(f"--samples {samples:,}: more than {MAX_RUNS:,} runs")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or not 1 <= workers <= 256:
        raise SweepError(f"--workers must be an integer in 1..256, got {workers!r}")
    if scheduler is not None:
        check_scheduler(scheduler)


def sweep(scenarios: list[str], vary: list[str], out_dir, samples: int = 10, seed: int = 0, kind: str = "lhs",
          scheduler: str | None = None, workers: int = 2, label: str = "", build=None, progress: bool = True,
          say=None, limit: int | None = None, no_build: bool = False) -> dict:
    """Run the sweep into ``out_dir`` (resuming it); the summary {runs, done_before, new, statuses, wall, ...}
    (``all_done``: nothing was left to run; ``interrupted``: "SIGINT" or "SIGTERM", the finished rows kept).
    ``limit``: stop after that many new rows (for tests of the resume)."""
    say = say or (lambda text: None)
    check_options(scenarios, samples, seed, workers, scheduler)
    todo_all = tasks(scenarios, vary, samples, seed, kind, label)
    out_dir = check_folder(out_dir, create=True)
    summary = {"scenarios": scenarios, "vary": vary, "samples": samples, "seed": seed, "design": kind,
               "label": label, "runs": len(todo_all), "done_before": 0, "new": 0,
               "workers": workers if not scheduler else None, "scheduler": scheduler, "statuses": {},
               "wall_seconds": 0.0, "runs_per_second": math.nan, "mean_run_seconds": math.nan,
               "mean_run_cpu_seconds": math.nan}
    lock = _lock(out_dir)
    try:
        fid, table = _own_table(out_dir, say)
        done = {r["run_id"] for r in table.rows}
        todo = [t for t in todo_all if t.run_id not in done]
        summary["done_before"] = len(todo_all) - len(todo)
        summary["sweep_folder"] = fid
        if not todo:
            summary["all_done"] = True
            write_csv(out_dir)
            return summary
        return _run(todo, out_dir, fid, summary, scheduler, workers, build, no_build, progress, limit)
    finally:
        lock.close()


def _lock(out_dir: Path):
    """An exclusive lock on DIR/.lock for the life of the sweep: two sweeps never append to one table."""
    f = _open_append(out_dir / LOCK)
    try:
        import fcntl
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except ImportError:         # not POSIX: no lock
        pass
    except OSError:
        f.close()
        raise SweepError(f"{out_dir}: another sweep is writing this folder; wait for it or use another --out") from None
    return f


@contextmanager
def _signals(handler):
    """SIGTERM -> ``handler`` (SIG_IGN: SIGINT too) while the block runs (main thread only), restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = (signal.SIGTERM,) if handler is not signal.SIG_IGN else (signal.SIGTERM, signal.SIGINT)
    old = {s: signal.signal(s, handler) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _on_term(signum, frame):
    raise _Terminated()


def _run(todo, out_dir, fid, summary, scheduler, workers, build, no_build, progress, limit) -> dict:
    writer = None
    client = cluster = None
    futures = []
    t_wall = None
    run_seconds = []
    with _quiet_dask(), _signals(_on_term):
        try:
            # the cluster first: a bad --scheduler fails before anything is built
            client, cluster = _client(scheduler, workers, out_dir / WORKER_LOG)
            ssps = prepare_ssps(sorted({t.scenario for t in todo}), build, no_build, copy_to=out_dir,
                                noisy={t.scenario for t in todo if any(k.startswith("noise.") for k in t.overrides)})
            writer = _Writer(out_dir, fid)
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
            with Progress(len(todo), label="sweep", enabled=progress, delay=0.0, unit="run") as bar:
                for fut in as_completed(futures):
                    try:
                        row = fut.result()
                    except Exception as exc:  # noqa: BLE001 - a lost worker etc.: recorded for that run
                        t = next(x for x in todo if f"rnsfmu-run-{x.run_id}" == fut.key)
                        row = {"run_id": t.run_id, "scenario": t.scenario, "sample": t.sample, "seed": t.seed,
                               "label": t.label, "level": t.level, "vary": t.vary, **t.overrides,
                               "status": "error", "message": one_line(exc)[:500]}
                    writer.write(row)
                    n += 1
                    if isinstance(row.get("run_seconds"), float):
                        run_seconds.append((row["run_seconds"], row["run_cpu_seconds"]))
                    summary["statuses"][row["status"]] = summary["statuses"].get(row["status"], 0) + 1
                    bar.update(n)
                    if limit is not None and n >= limit:
                        break
        except KeyboardInterrupt:
            summary["interrupted"] = "SIGINT"
        except _Terminated:
            summary["interrupted"] = "SIGTERM"
        finally:
            with _signals(signal.SIG_IGN):          # a second Ctrl-C does not tear the cleanup
                wall = time.perf_counter() - t_wall if t_wall is not None else 0.0
                if writer is not None:
                    writer.close()
                if client is not None:
                    try:
                        client.cancel(futures)
                    except Exception:  # noqa: BLE001
                        pass
                _close(client, cluster)
                write_csv(out_dir)
    summary["new"] = sum(summary["statuses"].values())
    summary["wall_seconds"] = wall
    summary["runs_per_second"] = summary["new"] / wall if wall > 0 else math.nan
    summary["mean_run_seconds"] = float(np.mean([a for a, _ in run_seconds])) if run_seconds else math.nan
    summary["mean_run_cpu_seconds"] = float(np.mean([b for _, b in run_seconds])) if run_seconds else math.nan
    summary["total_run_cpu_seconds"] = float(sum(b for _, b in run_seconds))
    with _open_append(out_dir / SUMMARIES) as f:
        f.write(json.dumps({**summary, "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}) + "\n")
    return summary


def scaling(scenario: str = "study1-rns", vary=("surface.stiffness",), samples: int = 16, workers=(1, 2),
            build=None, no_build: bool = False) -> dict:
    """How a sweep's throughput grows with its workers, measured so that a shared machine can show it.

    The same sweep (``samples`` runs of ``scenario``, ``vary`` drawn by LHS, seed 0) is run once per entry of
    ``workers`` into a fresh temporary folder (so nothing is resumed). Per worker count k: the wall throughput
    (runs / wall s, the stepping of the runs only: the cluster is up and the FMUs built before the clock starts),
    the CPU-based throughput k / (mean CPU s per run, the process time inside the worker), which is what k workers
    give when each has a core to itself, and the CPU share sum(run CPU s) / (k x wall s): the fraction of k cores
    the runs got (1 on an idle machine; on a loaded one the wall throughput shrinks by it, the CPU-based one does
    not). Speedups are relative to the first entry. ``load``: the 1-minute load average at the start of each."""
    rows = []
    for k in workers:
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
        with tempfile.TemporaryDirectory(prefix="rnsfmu-scaling-") as tmp:
            s = sweep([scenario], list(vary), Path(tmp) / "sweep", samples=samples, seed=0, workers=k, build=build,
                      progress=False, no_build=no_build)
        if s.get("interrupted"):
            raise SweepError(f"the {k}-worker sweep was interrupted ({s['interrupted']})")
        bad = {st: n for st, n in s["statuses"].items() if st != "ok"}
        if bad:
            raise SweepError(f"the {k}-worker sweep of {scenario} had failed runs: {bad}")
        wall, cpu = s["wall_seconds"], s["total_run_cpu_seconds"]
        rows.append({"workers": k, "runs": s["new"], "load": load, "wall_seconds": wall,
                     "runs_per_second": s["new"] / wall, "mean_run_cpu_seconds": s["mean_run_cpu_seconds"],
                     "cpu_runs_per_second": k / s["mean_run_cpu_seconds"], "cpu_share": cpu / (k * wall)})
    for r in rows:
        r["speedup"] = r["runs_per_second"] / rows[0]["runs_per_second"]
        r["cpu_speedup"] = r["cpu_runs_per_second"] / rows[0]["cpu_runs_per_second"]
    return {"scenario": scenario, "vary": list(vary), "samples": samples, "rows": rows}


def bare_run_seconds(scenario: str, build=None, repeat: int = 3, no_build: bool = False) -> tuple[float, float]:
    """The median (wall, CPU) time of one plain run (simulate the scenario's .ssp, its table and figures) here."""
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
    """The sweep from the command line: one line of summary (stdout), or one line on stderr for a refusal (exit 2),
    an interruption (Ctrl-C: 130, SIGTERM: 143; the finished rows kept) or a sweep with nothing left to do (0)."""
    try:
        check_options(args.scenarios, args.samples, args.seed, args.workers, args.scheduler)
        bare = bare_run_seconds(args.scenarios[0], args.build_dir, no_build=args.no_build) if args.bench else None
        s = sweep(args.scenarios, args.vary, args.out, args.samples, args.seed, args.design, args.scheduler,
                  args.workers, args.label, args.build_dir, progress=True, say=say, no_build=args.no_build)
    except SweepError as exc:
        print(f"rnsfmu sweep: {exc}", file=sys.stderr)
        return 2
    table = Path(args.out) / CSV
    if s.get("all_done"):
        print(f"{args.out}: all {s['runs']} runs already done (table: {table})")
        return 0
    if s.get("interrupted"):
        print(f"rnsfmu sweep: interrupted ({s['interrupted']}): {s['done_before'] + s['new']} of {s['runs']} runs "
              f"in {table}; rerun the same command to go on", file=sys.stderr)
        return 130 if s["interrupted"] == "SIGINT" else 143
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
    print(f"table: {table}")
    return 0
