"""One run of a scenario (or of an .ssp) on an engine, written with its provenance: what ``rnsfmu run``, the
reports (``rnsfmu report``, the m0 sweep of ``rnsfmu.families.spatial.report``) and the robot loop share, below the CLI.

Engines: ``ENGINES`` maps a name to ``fn(scenario, out_dir, delay=..., progress=..., [ssp=...]) -> Table``:
``fmpy`` (default; the scenario's .ssp on the project's fmpy runner, Gauss-Seidel or Jacobi with
``--delay``), ``libcosim`` (the same .ssp; always Jacobi, so always the one-sample delay) and
``reference`` (the reference simulation, no FMUs). ``execute`` builds the FMUs and packs the .ssp
(``engines.prepare``) before the run's clock starts, runs, computes the figures and writes NAME.csv, NAME.json and
NAME.meta.json (``provenance``) all or nothing. ``UsageError``: a usage error (the CLI's exit 2)."""
from __future__ import annotations

import datetime
import platform
import time
from importlib.metadata import version
from pathlib import Path
from typing import Callable

from . import __version__
from .engines import ResultsNotWritten, build_dir as resolve_build_dir, fmu_guids, metrics as figures, prepare
from .engines import run_fmpy, run_libcosim, run_reference, to_table, write_results
from .progress import say
from .sampling import UnstableRun
from .ssp import SSPRunError


def _reference_engine(scenario, out_dir=None, **opts):
    return run_reference(scenario, out_dir, **opts)


def _fmpy_engine(scenario, out_dir=None, delay=False, progress=True, **opts):
    """The .ssp of the scenario on fmpy: Gauss-Seidel, or Jacobi with the one-sample delay (``ssp``: the archive
    already packed, ``fmu_dir``: where its FMUs are built)."""
    return run_fmpy(scenario, out_dir, delay=delay, progress=progress, **opts)


def _libcosim_engine(scenario, out_dir=None, delay=True, progress=True, **opts):
    """The .ssp of the scenario on libcosim (Jacobi: always the one-sample delay)."""
    return run_libcosim(scenario, out_dir, delay=True, progress=progress, **opts)


ENGINES: dict[str, Callable] = {"reference": _reference_engine, "fmpy": _fmpy_engine, "libcosim": _libcosim_engine}
DEFAULT_ENGINE = "fmpy"
ALWAYS_DELAYED = {"libcosim"}      # engines that step all components in parallel
FMU_ENGINES = {"fmpy", "libcosim"}  # engines that run the scenario's .ssp (its FMUs built first)


# ------------------------------------------------------------------ helpers

class UsageError(Exception):
    pass


def out_folder(path, what: str = "--out") -> Path:
    """``path`` as an output folder: UsageError when it (or a parent of it) is an existing file."""
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists() and not p.is_dir():
            raise UsageError(f"{what} {path}: {p} is an existing file, not a folder")
    return path


def execute(scenario, engine: str, out_dir: Path, progress: bool = True, write: bool = True, delay: bool = False,
            build_dir=None, overrides=None, scenarios_file=None, base: str | None = None):
    """Run one scenario; write NAME.csv, NAME.json (the figures) and NAME.meta.json (provenance, units).
    Returns (table, metrics, error message, seconds): the seconds of the run alone; building the FMUs and
    packing the .ssp (``engines.prepare``, into ``build_dir``/fmus and ``out_dir``/ssp) come before the clock.
    ``overrides`` (the --set values), ``scenarios_file`` and ``base`` (the scenario's name when the run is named
    otherwise) are recorded in the provenance."""
    fn = ENGINES[engine]
    out_dir = out_folder(out_dir)
    is_file = isinstance(scenario, (str, Path))
    name = Path(scenario).stem if is_file else scenario.name
    delay = bool(delay or engine in ALWAYS_DELAYED) if is_file else bool(scenario.delay)
    opts, built, ssp, fmu_dir = {}, [], None, None
    t_build = time.perf_counter()
    if engine in FMU_ENGINES:
        fmu_dir = resolve_build_dir(build_dir) / "fmus"
        ssp, built = prepare(scenario, out_dir, fmu_dir, say=say, progress=progress)
        opts["ssp"] = ssp
    build_seconds = time.perf_counter() - t_build
    t0 = time.perf_counter()
    table, error = None, ""
    try:
        table = fn(scenario, out_dir, delay=delay, progress=progress, **opts)
    except (UnstableRun, SSPRunError) as exc:
        table = getattr(exc, "table", None)
        if table is None and getattr(exc, "partial", None) is not None:
            table = to_table(exc.partial, None if is_file else scenario)
        error = str(exc)
    seconds = time.perf_counter() - t0
    metrics = {}
    if not error:              # a bare .ssp's figures: the family its signals are of (engines.metrics)
        metrics = figures(table, None if is_file else scenario)
    if write:      # all or nothing (engines.write_results); the message says what was written
        raw = getattr(table, "raw", None) if ssp is not None and table is not None else None
        prov = provenance(scenario, engine, delay, overrides, scenarios_file, ssp,
                          raw.models if raw is not None else {}, seconds, build_seconds, built, fmu_dir, error)
        if base:
            prov["scenario"] = base
        try:
            csv = write_results(out_dir, name, table, prov, metrics, error)
            if error:
                error += (f" (rows so far written to {csv})" if csv is not None else
                          f" (no rows recorded; {out_dir / name}.meta.json says so)")
        except ResultsNotWritten as exc:
            error = f"{error} ({exc})" if error else str(exc)
    return table, metrics, error, seconds


def package_version() -> str:
    try:
        return version("rnsfmu")
    except Exception:  # noqa: BLE001 - not installed (a source tree on sys.path)
        return __version__


def provenance(scenario, engine, delay, overrides, scenarios_file, ssp, models, seconds, build_seconds, built,
               fmu_dir, error="") -> dict:
    """Where a run's numbers come from (the ``provenance`` of NAME.meta.json)."""
    is_file = isinstance(scenario, (str, Path))
    fmus = {}
    if ssp is not None and models:
        try:
            fmus = fmu_guids(ssp, models)
        except Exception as exc:  # noqa: BLE001 - recorded, never fatal: the run itself succeeded
            fmus = {"error": one_line(exc)}
    return {
        "scenario": Path(scenario).stem if is_file else scenario.name,
        "name": Path(scenario).stem if is_file else scenario.name,
        "family": None if is_file else scenario.family,
        "description": None if is_file else scenario.description,
        "ssp_file": str(Path(scenario).resolve()) if is_file else None,
        "scenarios_file": None if scenarios_file is None else str(Path(scenarios_file).resolve()),
        "engine": engine,
        "algorithm": "reference" if engine == "reference" else ("jacobi" if delay else "gauss-seidel"),
        "delay": bool(delay),
        "overrides": dict(overrides or {}),
        "rnsfmu_version": package_version(),
        "python": platform.python_version(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "run_seconds": round(seconds, 6),
        "build_seconds": round(build_seconds, 6),
        "fmus_built": list(built),
        "fmu_dir": None if fmu_dir is None else str(Path(fmu_dir).resolve()),
        "ssp": None if ssp is None else str(Path(ssp).resolve()),
        "fmus": fmus,
        "error": error or None,
    }


def one_line(text) -> str:
    """A message on one line (an FMU's log lines joined with ' | ')."""
    return " | ".join(ln.strip() for ln in str(text).splitlines() if ln.strip())


