"""The engines of ``rnsfmu run``: a scenario (planar or spatial) or an ``.ssp`` file -> the study's Table.

* ``reference``: the reference simulation (``rnsfmu.families.planar.study`` planar, ``rnsfmu.families.spatial.study`` spatial);
* ``fmpy``: the scenario's ``.ssp`` (its FMUs built first, content-hash cached) on the project's fmpy runner,
  Gauss-Seidel, or Jacobi with the one-sample delay;
* ``libcosim``: the same ``.ssp`` on libcosim (always Jacobi).

The FMUs go to one build folder, ``build_dir()``: ``--build-dir``, else ``$RNSFMU_BUILD_DIR``, else the user
cache folder (``user_cache_dir``); ``prepare`` builds (``ensure_fmus``: what it rebuilt) and packs before a run
starts, so a run's time is the run's alone; ``fmu_guids`` reads the GUIDs of the FMUs that ran.

The generic SSP layer (``rnsfmu.ssp``: archives, runners) knows no scenario; this module turns a scenario
into an archive and a run's signals back into the study's Table and figures through the scenario's family
(``rnsfmu.family``: ``Family.fmu_specs``, ``pack``, ``reference``, ``table``, ``metrics``), with no branch of its
own on the family; a bare .ssp's family is read off its signals once (``family.signals_family``).
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

from .family import family_of, get as get_family, signals_family
from .fmu import builder
from .metrics import write_json, write_meta
from .progress import Progress
from .ssp import SSPError, read_archive, simulate
from .ssp.cosim import simulate_libcosim
from .ssp.sspxml import UMASK

BUILD_DIR_ENV = "RNSFMU_BUILD_DIR"


def user_cache_dir(app: str = "rnsfmu") -> Path:
    """The per-user cache folder of ``app`` (the platformdirs rule): ``$XDG_CACHE_HOME/app`` or ``~/.cache/app``
    (Linux and other POSIX), ``~/Library/Caches/app`` (macOS), ``%LOCALAPPDATA%\\app\\Cache`` (Windows)."""
    if sys.platform == "win32":
        base = os.environ.get("LOCALAPPDATA") or str(Path.home() / "AppData" / "Local")
        return Path(base) / app / "Cache"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / app
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"   # the XDG spec: relative is invalid
    return base / app


def build_dir(explicit=None) -> Path:
    """Where the FMUs are built (``<it>/fmus``): ``explicit`` (``--build-dir``), else ``$RNSFMU_BUILD_DIR``, else
    the user cache folder (``user_cache_dir()``). The one place every command builds into and reuses from."""
    if explicit is not None and str(explicit) != "":
        return Path(explicit).expanduser()
    env = os.environ.get(BUILD_DIR_ENV, "")
    return Path(env).expanduser() if env else user_cache_dir()


def _is_ssp(x) -> bool:
    return isinstance(x, (str, Path)) and str(x).endswith(".ssp")


def fmu_specs(scenario) -> list:
    """The FmuSpecs of the FMUs the scenario's system needs (its family's; planar: the four of the paper's arm)."""
    return family_of(scenario).fmu_specs(scenario)


def _stale(spec, fmu_dir: Path) -> bool:
    """Whether the builder will rebuild ``spec`` (``builder.needs_build``); True when in doubt. Only for the message
    before a build: what was built is read off the files afterwards (``ensure_fmus``)."""
    try:
        return bool(builder.needs_build(spec, fmu_dir))
    except Exception:  # noqa: BLE001 - say "building", the files tell the truth
        return True


def _fingerprint(path: Path):
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


def ensure_fmus(scenario, fmu_dir, say=None, progress: bool = False) -> list[str]:
    """Build the FMUs the scenario needs into ``fmu_dir`` (unchanged ones are skipped); the model identifiers
    actually (re)built. ``say(text)`` is told "building ID into DIR" before each build (nothing when nothing is
    built); ``progress``: a bar over the FMUs being built (on a terminal)."""
    fmu_dir = Path(fmu_dir)
    specs = fmu_specs(scenario)
    stale = {id(s) for s in specs if _stale(s, fmu_dir)}
    built = []
    with Progress(len(stale), label="building FMUs", enabled=progress and bool(stale), delay=0.0,
                  unit="FMU") as bar:
        for spec in specs:
            mid = spec.model_identifier
            fmu = fmu_dir / f"{mid}.fmu"
            before = _fingerprint(fmu)
            if id(spec) in stale and say:
                say(f"building {mid} into {fmu_dir}")
            builder.build_fmu(spec, fmu_dir)
            if _fingerprint(fmu) != before:
                built.append(mid)
                if id(spec) not in stale and say:
                    say(f"built {mid} into {fmu_dir}")
            if id(spec) in stale:
                bar.update(sum(1 for s in specs[:specs.index(spec) + 1] if id(s) in stale))
    return built


def build_fmus(scenario, fmu_dir, progress=None) -> Path:
    """Build (or reuse) the FMUs the scenario's system needs into ``fmu_dir``; ``progress(model_identifier)`` is
    called before each one (built or skipped). Returns ``fmu_dir`` (``ensure_fmus``: what was built)."""
    fmu_dir = Path(fmu_dir)
    for spec in fmu_specs(scenario):
        if progress:
            progress(spec.model_identifier)
        builder.build_fmu(spec, fmu_dir)
    return fmu_dir


def pack(scenario, fmu_dir, out_dir) -> Path:
    """``out_dir/<scenario>.ssp`` of a resolved scenario, from the FMUs in ``fmu_dir`` (its family's system)."""
    return family_of(scenario).pack(scenario, fmu_dir, out_dir)


def ssp_path(scenario_or_path, out_dir=None, fmu_dir=None) -> Path:
    """An .ssp path as it is; a scenario packed (FMUs built into ``fmu_dir``, default ``build_dir()/fmus``) into
    out_dir/ssp (default ``build_dir()/ssp``)."""
    return prepare(scenario_or_path, out_dir, fmu_dir)[0]


def prepare(scenario_or_path, out_dir=None, fmu_dir=None, say=None, progress: bool = False) -> tuple[Path, list[str]]:
    """What a run of an FMU engine needs before it starts: (the .ssp, the model identifiers built). An .ssp path
    as it is (nothing built); a scenario's FMUs built into ``fmu_dir`` (default ``build_dir()/fmus``; see
    ``ensure_fmus`` for ``say``, ``progress``) and its .ssp packed into ``out_dir/ssp`` (default
    ``build_dir()/ssp``)."""
    if _is_ssp(scenario_or_path):
        return Path(scenario_or_path), []
    fmu_dir = Path(fmu_dir) if fmu_dir is not None else build_dir() / "fmus"
    built = ensure_fmus(scenario_or_path, fmu_dir, say=say, progress=progress)
    root = Path(out_dir) if out_dir is not None else build_dir()
    return pack(scenario_or_path, fmu_dir, root / "ssp"), built


def fmu_guids(ssp, models: dict) -> dict[str, dict[str, str]]:
    """component -> {"model_identifier", "guid"} of the FMUs in the archive ``ssp`` that ran (``models``: a run's
    ``RawResult.models``, component -> model identifier), read from their modelDescription.xml; the GUID is
    None for a model the archive does not hold."""
    guids = read_archive(ssp).guids()
    return {comp: {"model_identifier": mid, "guid": guids.get(mid)} for comp, mid in sorted(models.items())}


def to_table(raw, scenario=None):
    """The study's Table of a run's signals: the scenario's family's, or for a bare .ssp (``scenario`` None) the
    family its signals are of (``family.signals_family``)."""
    fam = family_of(scenario) if scenario is not None else signals_family(raw)
    return fam.table(raw, scenario)


def run_ssp(scenario_or_path, algorithm="gauss-seidel", step=None, stop=None, progress=False, out_dir=None,
            fmu_dir=None, ssp=None):
    """Run on fmpy; the study's Table (``.raw``: the signals). ``ssp``: the scenario's archive already packed
    (``prepare``), so nothing is built here."""
    bar = (lambda total, label: Progress(total, label=label)) if progress else None
    path = Path(ssp) if ssp is not None else ssp_path(scenario_or_path, out_dir, fmu_dir)
    raw = simulate(path, algorithm=algorithm, step=step, stop=stop, progress=bar)
    t = to_table(raw, None if _is_ssp(scenario_or_path) else scenario_or_path)
    t.raw = raw
    return t


def run_ssp_libcosim(scenario_or_path, step=None, stop=None, progress=False, out_dir=None, fmu_dir=None, ssp=None):
    """Run on libcosim (Jacobi); the same Table (``ssp``: as ``run_ssp``)."""
    path = Path(ssp) if ssp is not None else ssp_path(scenario_or_path, out_dir, fmu_dir)
    raw = simulate_libcosim(path, step=step, stop=stop, progress=progress)
    t = to_table(raw, None if _is_ssp(scenario_or_path) else scenario_or_path)
    t.raw = raw
    return t


def run_fmpy(scenario_or_path, out_dir=None, delay=None, progress=False, fmu_dir=None, **opts):
    """Engine ``fmpy``: Gauss-Seidel, or Jacobi with ``delay=True`` (or the scenario's ``delay``)."""
    delay = getattr(scenario_or_path, "delay", False) if delay is None else delay
    return run_ssp(scenario_or_path, "jacobi" if delay else "gauss-seidel", progress=progress, out_dir=out_dir,
                   fmu_dir=fmu_dir, **opts)


def run_libcosim(scenario_or_path, out_dir=None, delay=None, progress=False, fmu_dir=None, **opts):
    """Engine ``libcosim``: always Jacobi (the one-sample delay); refuses ``delay=False`` explicitly given."""
    if delay is False:
        raise SSPError("libcosim steps its components in parallel (Jacobi): it has the one-sample delay; "
                       "run with --delay (or use --engine fmpy for Gauss-Seidel)")
    return run_ssp_libcosim(scenario_or_path, progress=progress, out_dir=out_dir, fmu_dir=fmu_dir, **opts)


def run_reference(scenario, out_dir=None, delay=None, progress=True, **unused):
    """Engine ``reference``: the family's reference simulation (no FMUs; ``ssp``, ``fmu_dir`` ignored)."""
    del out_dir, unused
    return family_of(scenario).reference(scenario, delay=delay, progress=progress)


def metrics(table, scenario=None) -> dict[str, float]:
    """The figures of a run: the scenario's family's; without a scenario (a bare .ssp) those of the family its
    signals are of (``table.raw``), the planar figures for a table without signals."""
    if scenario is not None:
        return family_of(scenario).metrics(table, scenario)
    raw = getattr(table, "raw", None)
    return (signals_family(raw) if raw is not None else get_family("planar")).metrics(table)


# --------------------------------------------------------------------------- a run's files

RESULT_SUFFIXES = (".csv", ".partial.csv", ".json", ".meta.json")


class ResultsNotWritten(OSError):
    """A run's files could not be written (a full disk, ``ulimit -f``, a read-only folder); nothing was replaced."""


def result_paths(out_dir, name: str) -> dict[str, Path]:
    """The files of run ``name`` in ``out_dir``: csv, partial (NAME.partial.csv), json, meta. ``name`` must be
    a plain file name (scenario names are checked at load; this is the last guard before a file is written)."""
    if not name or name in (".", "..") or Path(name).name != name or "/" in name or "\\" in name or "\0" in name:
        raise SSPError(f"run name {name!r} is not a plain file name; nothing written")
    out_dir = Path(out_dir)
    return {key: out_dir / f"{name}{suffix}" for key, suffix in zip(("csv", "partial", "json", "meta"),
                                                                     RESULT_SUFFIXES)}


def write_results(out_dir, name: str, table, provenance: dict, metrics: dict, error: str = "") -> Path | None:
    """Write a run's files all or nothing; returns the CSV written (None: no rows to write).

    A run that ended: NAME.csv (the rows), NAME.json (the figures), NAME.meta.json (provenance, units); a stale
    NAME.partial.csv of an earlier failed run is removed. A run that failed (``error``): its rows so far in
    NAME.partial.csv (when it has a table) and NAME.meta.json with the error; an earlier run's NAME.csv and
    NAME.json are removed, so no file of this name describes another run than the last. Every file is written to
    a fresh temporary file beside it first (``sspxml.atomic_write``'s way) and renamed into place only once all
    are complete: a failure while writing (a full disk) raises ``ResultsNotWritten`` and leaves the folder as it
    was (no file cut mid-number beside an older, complete one)."""
    paths = result_paths(out_dir, name)
    out_dir = Path(out_dir)
    csv = None if table is None else paths["partial" if error else "csv"]
    provenance = dict(provenance, csv=None if csv is None else csv.name, partial=bool(error))
    staged: list[tuple[str, Path]] = []

    def stage(final: Path, writer) -> None:
        fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=out_dir)
        os.close(fd)
        staged.append((tmp, final))
        writer(Path(tmp))
        os.chmod(tmp, 0o644 & ~UMASK)

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        if csv is not None:
            stage(csv, table.write_csv)
        stage(paths["meta"], lambda p: write_meta(p, provenance, table.columns if table is not None else (), metrics))
        if not error:
            stage(paths["json"], lambda p: write_json(metrics, p))
    except OSError as exc:
        for tmp, _ in staged:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        raise ResultsNotWritten(f"cannot write the files of {name} into {out_dir}: "
                                f"{exc.strerror or exc}; nothing of this run was written (the folder is as it "
                                f"was)") from None
    stale = [paths["csv"], paths["json"]] if error else [paths["partial"]]
    for path in stale:
        if path != csv:
            try:
                path.unlink()
            except FileNotFoundError:
                pass
    for tmp, final in staged:
        os.replace(tmp, final)
    return csv
