"""The ``rnsfmu`` command line.

Subcommands (one function pair each: ``_add_NAME(parser)`` and ``cmd_NAME(args) -> exit code``,
listed in ``SUBCOMMANDS``; each imports its module only when it runs):

* ``rnsfmu list`` the scenarios; ``rnsfmu params SCENARIO`` every name ``--set`` accepts (``settable``: derived
  from what the scenario resolution accepts);
* ``rnsfmu run SCENARIO|FILE.ssp [--engine fmpy|libcosim|reference] [--out DIR] [--delay]
  [--set NAME=VALUE ...] [--scenarios-file FILE.toml] [--build-dir DIR]`` writes DIR/NAME.csv (the recorded
  table), DIR/NAME.json (the metrics) and DIR/NAME.meta.json (provenance, units); with ``--set`` and no ``--out``
  NAME carries the overrides (``study1-rns@kp=50``), and no run writes over one with other overrides;
* ``rnsfmu report [--engine ENGINE] [--out DIR]`` runs every planar scenario, prints one table
  beside the paper's figures and writes the plots like Figs. 4-8; ``--spatial`` (or panda-* names in
  ``--scenarios``) the spatial study, ``--sampling``, ``--m0-sweep`` its extra runs;
* ``rnsfmu build [--arm NAME | --urdf FILE --root LINK --tip LINK]``, ``export-c``, ``bench``, ``analyze``:
  the FMUs (planar, or of a spatial arm), the C export, the benchmark, the linear analysis;
* ``rnsfmu sweep SCENARIO... --vary NAME=SPEC ... --out DIR`` many runs with perturbed parameters (the
  controller's model against the true plant) on Dask, one table DIR/runs.csv, resumable; ``rnsfmu sweep-report
  DIR`` its degradation curves and tables (``rnsfmu.sweep``, ``rnsfmu.sweep_report``, docs/robustness.md).

The FMUs are built into one folder, ``engines.build_dir()`` (``--build-dir``, ``$RNSFMU_BUILD_DIR``, the user
cache), before a run's clock starts; a command says "building ID into DIR" only for an FMU it rebuilds.

Engines (``rnsfmu.runs``, with ``execute``: one run and its files): ``ENGINES`` maps a name to
``fn(scenario, out_dir, delay=..., progress=..., [ssp=...]) -> Table``:
``fmpy`` (default; the scenario's .ssp on the project's fmpy runner, Gauss-Seidel or Jacobi with
``--delay``), ``libcosim`` (the same .ssp; always Jacobi, so always the one-sample delay) and
``reference`` (the reference simulation, no FMUs).

Exit codes: 0 ok; 1 an unstable run (after writing the rows it has); 2 a usage error (unknown
scenario, bad --set, ...), printed as one line on stderr.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import difflib
import hashlib
import json
import os
import re
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from . import analysis, bench, robot, sweep, sweep_report
from .claw import export_scenario, select_scenario
from .controller import Controller
from .controller.kinds import KINDS
from .crosscheck import crosscheck
from .engines import build_dir, ensure_fmus, pack
from .families.spatial import realism
from .families.spatial.report import format_m0_table, m0_scenarios, plot_m0, spatial_scenario
from .family import families, get as get_family
from .fmu import builder
from .fmu.export_c import export_c
from .plant.arms import arm_description, urdf_arm
from .plant.description import DescriptionError
from .progress import BuildProgress, Progress, say
from .report import Run
# the engines, one run and its provenance (rnsfmu.runs: the reports and the robot loop use them too)
from .runs import (ALWAYS_DELAYED, DEFAULT_ENGINE, ENGINES, FMU_ENGINES, UsageError, execute,  # noqa: F401
                   one_line, out_folder, package_version, provenance)
from .scenarios import (ScenarioError, load_scenario, parse_assignment, plant_system, scenario_family,
                        scenario_names, scenario_tables)
# the names --set accepts (params, _suggest): each family's (Family.settable); Settable and _text are read by tests
from .settable import PARAM_GROUPS, Settable, settable, text as _text  # noqa: F401
from .ssp import SSPError, diagram, runner

DEFAULT_OUT = "results"


def _overrides(assignments) -> dict:
    out = {}
    for text in assignments or []:
        name, value = parse_assignment(text)
        out[name] = value
    return out


def _load(name, assignments, delay=False):
    ov = _overrides(assignments)
    if delay:
        ov["delay"] = True
    return load_scenario(name, **ov)


# ------------------------------------------------------------------ run

def _add_run(p: argparse.ArgumentParser):
    p.add_argument("scenario", help="scenario name (`rnsfmu list` shows them) or an .ssp file")
    _add_engine(p)
    p.add_argument("--out", default=None, help=f"output folder (default: {DEFAULT_OUT}; with --set and no --out the "
                   f"files are named NAME@NAME=VALUE..., so the baseline's are never overwritten)")
    p.add_argument("--delay", action="store_true", help="one-sample delay (Jacobi) instead of Gauss-Seidel")
    p.add_argument("--set", dest="assignments", action="append", metavar="NAME=VALUE",
                   help="override a scenario entry or parameter by name (repeatable); "
                        "`rnsfmu params SCENARIO` lists every name with its unit and default")
    p.add_argument("--scenarios-file", type=Path, metavar="FILE.toml",
                   help="also read the [scenarios.NAME] tables of this file (its own [defaults] / [spatial_defaults] "
                        "if it has them; an arm may be a URDF: arm = { urdf, root, tip, name, q0 })")
    _add_build_dir(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


SUFFIX_MAX = 120          # characters of an override suffix before it is shortened (with a hash)


def override_suffix(assignments) -> str:
    """The file-name suffix of a run with ``--set`` (in the order given): ``@kp=50@k_null=1``; ``__`` read as
    ``.``; every character but letters, digits and ``._,+-=`` becomes ``_``; a long one is cut and ends
    in a hash of the whole."""
    parts = []
    for text in assignments or []:
        name, _, value = str(text).partition("=")
        parts.append(f"{name.strip().replace('__', '.')}={value.strip()}")
    suffix = "".join("@" + re.sub(r"[^A-Za-z0-9._,+=-]", "_", part) for part in parts)
    if len(suffix) > SUFFIX_MAX:
        digest = hashlib.sha256(suffix.encode()).hexdigest()[:10]
        suffix = suffix[:SUFFIX_MAX - 12] + "~" + digest
    return suffix


def _jsonable(value):
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _refuse_overwrite(out: Path, name: str, overrides: dict) -> None:
    """Refuse to write over NAME.csv/.json of a run with other overrides (the sidecar NAME.meta.json says which;
    files without one count as a baseline, no overrides)."""
    if not ((out / f"{name}.csv").exists() or (out / f"{name}.json").exists()):
        return
    recorded = {}
    try:
        recorded = json.loads((out / f"{name}.meta.json").read_text())["provenance"]["overrides"] or {}
    except (OSError, ValueError, KeyError, TypeError):
        pass
    if recorded != overrides:
        def show(ov):
            return ", ".join(f"{k}={v}" for k, v in ov.items()) or "none (the baseline)"
        raise UsageError(f"{out / name}.csv holds a run with overrides {show(recorded)}; this one has "
                         f"{show(overrides)}: give another --out (or remove those files)")


def cmd_run(args) -> int:
    delay = args.delay or args.engine in ALWAYS_DELAYED
    out = Path(args.out if args.out is not None else DEFAULT_OUT)
    if args.scenario.endswith(".ssp"):
        if args.engine == "reference" or args.assignments or args.scenarios_file:
            raise UsageError("an .ssp file runs as it is on --engine fmpy or libcosim (no --set, no --scenarios-file)")
        scenario, name, base, given = args.scenario, Path(args.scenario).stem, None, {}
    else:
        ov = _overrides(args.assignments)
        given = {k.replace("__", "."): _jsonable(v) for k, v in ov.items()}
        if delay:
            ov["delay"] = True
        scenario = load_scenario(args.scenario, scenarios_file=args.scenarios_file, **ov)
        base = scenario.name
        if args.assignments and args.out is None:          # never over the baseline's files
            scenario = dataclasses.replace(scenario, name=scenario.name + override_suffix(args.assignments))
        name = scenario.name
    _refuse_overwrite(out, name, given)
    _, metrics, error, seconds = execute(scenario, args.engine, out, progress=not args.no_progress, delay=delay,
                                         build_dir=args.build_dir, overrides=given,
                                         scenarios_file=getattr(args, "scenarios_file", None), base=base)
    if error:
        print(f"rnsfmu: error: {one_line(error)}", file=sys.stderr)
        return 1
    width = max(map(len, metrics))
    for k, v in metrics.items():
        print(f"{k.ljust(width)}  {v:.6g}")
    print(f"wrote {out / (name + '.csv')}, .json and .meta.json (units, provenance) ({seconds:.1f} s)")
    return 0


# ------------------------------------------------------------------ report

def _add_report(p: argparse.ArgumentParser):
    _add_engine(p)
    p.add_argument("--out", default=None, help=f"output folder (default: {DEFAULT_OUT}; required with --set, so the "
                   f"baseline's files and plots are never overwritten)")
    p.add_argument("--delay", action="store_true", help="one-sample delay (Jacobi) in every run")
    p.add_argument("--set", dest="assignments", action="append", metavar="NAME=VALUE",
                   help="override applied to every scenario (repeatable; needs --out; `rnsfmu params SCENARIO` "
                        "lists the names)")
    p.add_argument("--scenarios", nargs="+", help="only these scenarios, planar and/or spatial (panda-...) "
                   "(default: every planar scenario, or with --spatial every spatial one)")
    p.add_argument("--spatial", action="store_true",
                   help="the spatial study (every panda-* scenario; docs/spatial-study.md): its tables and "
                        "spatial_*.png; with --scenarios, added to those")
    p.add_argument("--sampling", metavar="T1,T2,...", type=_periods,
                   help="spatial runs at each of these sampling periods [s] (the substep stays), e.g. "
                        "--sampling 1e-3,1e-4: the 1 ms runs keep their names, the others are named "
                        "NAME-0.1ms ... and plotted as spatial_*-0.1ms.png (default: the scenarios' own)")
    p.add_argument("--m0-sweep", nargs="?", const=",".join(f"{m:g}" for m in _M0_DEFAULT), default=None,
                   type=_periods, metavar="M0,M0,...",
                   help="also sweep the controller's base mass m0 [kg] (model.base.mass; the plant unchanged) "
                        "of --m0-scenario, at every --sampling period: its table of the joint gap per circle "
                        f"and m0_sweep.png (default masses: {', '.join(f'{m:g}' for m in _M0_DEFAULT)}); "
                        "alone, only the sweep runs")
    p.add_argument("--m0-scenario", default="panda-rns21", help="the scenario of --m0-sweep (default: panda-rns21)")
    p.add_argument("--flex", action="store_true", help="the flexible-base study (every flex-* scenario; "
                   "docs/flexible-base.md): its tables and flex_*.png; with --scenarios, added to those")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")
    p.add_argument("--realism", action="store_true", help="the realism study (issue 19, docs/realism.md): every "
                   "spatial law and the deployable ones under friction, payload, inertial draws, FCI gravity and delay; "
                   "OUT/realism/realism_table.md (engine reference or fmpy)")
    realism.add_arguments(p)
    _add_build_dir(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


_M0_DEFAULT = (10.0, 100.0, 1.0e3, 1.0e4)


def _periods(text: str) -> list[float]:
    """'1e-3,1e-4' -> [0.001, 0.0001] (positive numbers)."""
    try:
        values = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive numbers, got {text!r}")
    return values


def cmd_report(args) -> int:
    """The planar report (the default), the spatial study (--spatial, panda-* in --scenarios), the m0 sweep."""
    if getattr(args, "realism", False):
        return realism.cmd_realism(args, UsageError)
    names = list(args.scenarios or [])
    if args.spatial:
        names += [n for n in scenario_names("spatial") if n not in names]
    if getattr(args, "flex", False):
        names += [n for n in scenario_names("flex") if n not in names]
    if not names and args.m0_sweep is None:
        names = scenario_names("planar")
    for n in names:
        if n not in scenario_names():
            raise UsageError(f"unknown scenario {n!r}; valid: {', '.join(scenario_names())}")
    if args.assignments and args.out is None:
        raise UsageError(f"--set changes every run of the report: give --out DIR ({DEFAULT_OUT}/ keeps the "
                         f"baseline's files and plots)")
    out = Path(args.out if args.out is not None else DEFAULT_OUT)
    delay = args.delay or args.engine in ALWAYS_DELAYED
    ov = _overrides(args.assignments)
    given = {k.replace("__", "."): _jsonable(v) for k, v in ov.items()}
    if delay:
        ov["delay"] = True
    groups = {fam.name: {} for fam in families()}     # family -> its runs' scenarios; all errors before any run
    for n in names:
        fam = get_family(scenario_family(n))
        groups[fam.name].update(fam.report_scenarios(n, ov, args.sampling))
    sweep = {}
    if args.m0_sweep is not None:
        periods = args.sampling or [spatial_scenario(args.m0_scenario, ov).sampling_period]
        sweep = m0_scenarios(args.m0_sweep, periods, args.m0_scenario, ov)

    total = sum(map(len, groups.values())) + len(sweep)
    bar = Progress(total, label="report", enabled=not args.no_progress, delay=0.0, unit="run")
    done = 0

    def run_all(scenarios):
        nonlocal done
        runs = {}
        for name, sc in scenarios.items():
            table, metrics, error, seconds = execute(sc, args.engine, out, progress=not args.no_progress,
                                                     build_dir=args.build_dir, overrides=given)
            runs[name] = Run(sc, None if error else table, metrics, error, seconds)
            done += 1
            bar.update(done)
        return runs
    paths, failed = [], False
    with bar:
        # (the report's part, its table, its plots): each family's, then the m0 sweep's
        parts = [(runs, fam.format_table, fam.plot) for fam in families() if (runs := groups[fam.name])]
        parts += [(sweep, format_m0_table, plot_m0)] if sweep else []
        all_runs = [(run_all(scenarios), table, plot) for scenarios, table, plot in parts]
    for runs, table, plot in all_runs:
        failed |= any(r.error for r in runs.values())
        print(table(runs, args.engine))
        print()
        if not args.no_plots:
            paths += plot(runs, out)
    if paths:
        print("plots:\n" + "\n".join(f"  {p}" for p in paths))
    return 1 if failed else 0


# ------------------------------------------------------------------ list, params

def _add_list(p: argparse.ArgumentParser):
    p.add_argument("--scenarios-file", type=Path, metavar="FILE.toml", help="also the scenarios of this file")


def cmd_list(args) -> int:
    """The scenarios, planar then spatial, with their descriptions."""
    data = scenario_tables(args.scenarios_file)["scenarios"]
    names = scenario_names(scenarios_file=args.scenarios_file)
    width = max(map(len, names))
    by_family: dict[str, list[str]] = {}
    for n in names:
        by_family.setdefault(scenario_family(n, args.scenarios_file), []).append(n)
    for fam in families():
        group, title = by_family.get(fam.name, []), fam.title
        if not group:
            continue
        print(f"{title}:")
        for n in group:
            print(f"  {n.ljust(width)}  {data[n].get('description', '')}")
        print()
    print("`rnsfmu params SCENARIO` lists what --set can change; `rnsfmu run SCENARIO` runs one.")
    return 0


def _add_params(p: argparse.ArgumentParser):
    p.add_argument("scenario", help="a scenario name (`rnsfmu list`)")
    p.add_argument("--scenarios-file", type=Path, metavar="FILE.toml", help="also the scenarios of this file")
    p.add_argument("--set", dest="assignments", action="append", metavar="NAME=VALUE",
                   help="show the defaults with these overrides (e.g. --set controller=os for the other law's names)")


def cmd_params(args) -> int:
    """Every name --set accepts for a scenario: grouped, with default, unit and description."""
    ov = _overrides(args.assignments)
    s = load_scenario(args.scenario, scenarios_file=args.scenarios_file, **ov)
    rows = settable(args.scenario, args.scenarios_file, ov)
    print(f"{s.name} ({s.family}, {s.controller.upper()}-C, arm {s.arm}): {s.description}")
    print("Set any NAME below with `--set NAME=VALUE` (repeatable): a list as a,b,c; `__` may stand for `.`; "
          "plant.NAME or controller.NAME set one side of a name both have.")
    wn = max(len(r.name + (" (" + ", ".join(r.aliases) + ")" if r.aliases else "")) for r in rows)
    wd = min(max(len(r.default) for r in rows), 24)
    wu = max(len(r.unit) for r in rows)
    for group in PARAM_GROUPS:
        members = [r for r in rows if r.group == group]
        if not members:
            continue
        print(f"\n{group}:")
        print(f"  {'NAME'.ljust(wn)}  {'DEFAULT'.ljust(wd)}  {'UNIT'.ljust(wu)}  DESCRIPTION")
        for r in members:
            label = r.name + (" (" + ", ".join(r.aliases) + ")" if r.aliases else "")
            if len(r.default) > wd:                    # a long default on its own line, the columns kept
                print(f"  {label.ljust(wn)}  {r.default}")
                label, default = "", ""
            else:
                default = r.default
            print(f"  {label.ljust(wn)}  {default.ljust(wd)}  {r.unit.ljust(wu)}  {r.description}".rstrip())
    return 0


# ------------------------------------------------------------------ parser

def _add_engine(p):
    p.add_argument("--engine", choices=sorted(ENGINES), default=DEFAULT_ENGINE,
                   help=f"simulation engine (default: {DEFAULT_ENGINE}; libcosim always has the one-sample delay)")


BUILD_DIR_HELP = ("where the FMUs are built and reused (DIR/fmus; unchanged ones are not rebuilt); default: "
                  "$RNSFMU_BUILD_DIR, else the user cache folder ($XDG_CACHE_HOME/rnsfmu or ~/.cache/rnsfmu)")


def _add_build_dir(p):
    p.add_argument("--build-dir", type=Path, metavar="DIR", help=BUILD_DIR_HELP)


def _add_build_dir_to_build(p):
    """``rnsfmu build``'s ``--build-dir DIR``: the same folder as its ``--out`` (DIR/fmus, DIR/ssp), whose default
    becomes the build folder every command uses (``engines.build_dir()``: $RNSFMU_BUILD_DIR or the user cache)."""
    p.add_argument("--build-dir", dest="out", type=Path, metavar="DIR",
                   help="the same as --out; " + BUILD_DIR_HELP + f" (now: {build_dir()})")
    p.set_defaults(out=build_dir())


def _add_arm(p: argparse.ArgumentParser, arm_help: str, what: str, names: str):
    """--arm NAME | --urdf FILE with --root, --tip, --q0, --name (build and export-c)."""
    arm = p.add_mutually_exclusive_group()
    arm.add_argument("--arm", help=arm_help)
    arm.add_argument("--urdf", type=Path, help=f"{what} of the serial chain --root .. --tip of this URDF file")
    p.add_argument("--root", help="with --urdf: the chain's root (base) link")
    p.add_argument("--tip", help="with --urdf: the chain's tip link (the TCP frame)")
    p.add_argument("--q0", help="with --urdf: the start pose, comma-separated joint angles [rad] (default: zeros)")
    p.add_argument("--name", help=f"with --urdf: the arm's name in the {names} names (default: the URDF robot's)")


def _add_build(p: argparse.ArgumentParser):
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="the build folder: the FMUs go to DIR/fmus, the scenarios' .ssp archives to DIR/ssp (default: "
                        "the build folder every command uses: $RNSFMU_BUILD_DIR, else the user cache folder "
                        "($XDG_CACHE_HOME/rnsfmu or ~/.cache/rnsfmu))")
    _add_arm(p, "the FMUs of a known spatial arm (panda) and its scenarios' .ssp; default: the planar FMUs of the "
                "paper's arm and its scenarios", "the FMUs", "FMU")
    p.add_argument("--platforms", metavar="LIST",
                   help="comma-separated FMI 2.0 platforms to build binaries for: linux64, win64, darwin64 "
                        "(x86_64 + arm64 in one universal file), or 'all' (default: this machine's platform only; "
                        "said on stderr; win64 and darwin64 need the cross compiler: pip install 'rnsfmu[cross]')")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2,
                   help="FMI version of the FMUs: 2 (default; OUT/fmus and the scenarios' .ssp) or 3 (the same "
                        "FMUs as FMI 3.0 co-simulation FMUs with array variables and adjoint derivatives, into "
                        "OUT/fmus3, no .ssp; docs/fmi3.md)")
    p.add_argument("--scalar", action="store_true",
                   help="with --fmi 3: scalar variables named as in FMI 2 (theta[1] ...) instead of arrays, for "
                        "importers that take no FMI 3 arrays; the FMUs are <id>_scalar.fmu (docs/fmi3.md)")
    _add_build_dir_to_build(p)


def _urdf_description(args):
    """The arm of ``--urdf FILE --root LINK --tip LINK [--q0 ...] [--name NAME]`` (``plant.arms.urdf_arm``)."""
    if not (args.root and args.tip):
        raise UsageError("--urdf needs --root LINK and --tip LINK")
    spec = {"urdf": str(args.urdf), "root": args.root, "tip": args.tip}
    if args.name:
        spec["name"] = args.name
    if args.q0:
        try:
            spec["q0"] = [float(v) for v in args.q0.split(",")]
        except ValueError:
            raise UsageError(f"--q0 expects comma-separated numbers, got {args.q0!r}") from None
    return arm_description(urdf_arm(spec))


def cmd_build(args) -> int:
    """Build the FMUs (unchanged inputs are not rebuilt) and pack every scenario's .ssp with them."""
    t0 = time.perf_counter()
    fmi_version = getattr(args, "fmi", 2)
    fmi3 = fmi_version == 3
    scalar = bool(getattr(args, "scalar", False))
    if scalar and not fmi3:
        raise UsageError("--scalar needs --fmi 3 (the FMI 2 FMUs have scalar variables only)")
    fmu_dir = args.out / ("fmus3" if fmi3 else "fmus")
    try:
        text = getattr(args, "platforms", None)
        asked = builder.parse_platforms(text) if text else builder.default_platforms()
    except builder.BuildError as exc:
        raise UsageError(str(exc)) from None
    platforms = [p for p in asked if builder.toolchain(p) is not None]
    skipped = [p for p in asked if p not in platforms]
    print("platforms: " + ", ".join(f"{p} ({builder.toolchain(p).name})" for p in platforms)
          + "".join(f"; {p} skipped: {builder.MISSING_HINT[p]}" for p in skipped), file=sys.stderr)
    if not platforms:
        raise UsageError(f"none of the platforms {', '.join(asked)} can be built on this machine")

    # "building ID" (and the compile progress) only for an FMU that is rebuilt: the builder tells BuildProgress
    say = None
    paths = []
    with builder.using_platforms(platforms), builder.reporting(BuildProgress(jobs=builder.compile_jobs())):
        if args.urdf is not None or args.arm is not None:
            from .fmu.spatial_models import build_arm
            from .plant.arms import arm_description
            desc = _urdf_description(args) if args.urdf is not None else arm_description(args.arm)
            if desc.plane is not None:
                raise UsageError(f"arm {desc.name!r} is planar: `rnsfmu build` without --arm builds its FMUs")
            if desc.n < 6:
                raise UsageError(f"arm {desc.name!r} has {desc.n} joints: the 6-D pose task needs at least 6")
            paths += list(build_arm(desc, fmu_dir, name=desc.name, progress=say, fmi_version=fmi_version,
                                    scalar=scalar).values())
            if args.arm is not None and not fmi3:
                names = [n for n in scenario_names("spatial") if load_scenario(n).arm == args.arm]
                paths += [pack(load_scenario(n), fmu_dir, args.out / "ssp") for n in names]
        else:
            from .fmu.models import build_all
            paths += list(build_all(fmu_dir, progress=say, fmi_version=fmi_version, scalar=scalar).values())
            if not fmi3:
                paths += [pack(load_scenario(n), fmu_dir, args.out / "ssp") for n in scenario_names("planar")]
    for path in paths:
        print(path)
    print(f"{len(paths)} files in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


def _add_export_c(p: argparse.ArgumentParser):
    p.add_argument("controller", choices=list(KINDS), help="the control law to export")
    p.add_argument("dir", type=Path, help="output folder (created)")
    _add_arm(p, "the spatial law of a known arm (panda); without --arm/--urdf/--scenario: the planar law of the "
                "paper's 3R arm", "the spatial law", "C")
    p.add_argument("--scenario", help="spatial: the scenario whose controller parameters are the defaults and whose "
                                      "reference run gives the recorded inputs (default: ARM-LAW if it exists, else "
                                      "[spatial_defaults] with this arm); its arm, if --arm/--urdf are not given")
    p.add_argument("--scenarios-file", type=Path, default=None, help="a user scenarios file (TOML)")
    p.add_argument("--record-time", type=float, metavar="S",
                   help="spatial: record the first S seconds of the reference run (default: the whole run)")


def cmd_export_c(args) -> int:
    """Write the law as plain C: spatial (--arm, --urdf, --scenario; rnsfmu.claw.export_scenario) or the planar 3R law
    (CasADi-generated source, header, example main.c, Makefile)."""
    for parent in (args.dir, *args.dir.parents):
        if parent.exists() and not parent.is_dir():
            raise UsageError(f"export-c DIR {args.dir}: {parent} is an existing file, not a folder")
    if args.arm is not None or args.urdf is not None or args.scenario is not None:
        return _export_c_spatial(args)
    if args.root or args.tip or args.q0 or args.name or args.record_time is not None:
        raise UsageError("--root, --tip, --q0, --name go with --urdf, --record-time with a spatial export "
                         "(--arm, --urdf or --scenario)")
    plant = plant_system()
    ctrl = Controller(plant.arm, args.controller, surface=plant.surface_model())
    sc = load_scenario(f"study1-{args.controller}")        # defaults: the study's parameters

    def with_values(params, values):
        return [dataclasses.replace(p, value=float(v)) for p, v in zip(params, values)]

    # A situation in which the law has work to do: the arm at rest at the study's start pose, in contact but
    # pressing with 2 N less than the 10 N wanted, the reference 1 cm ahead along the arc and accelerating.
    example = dict(theta=sc.theta0, theta_dot=np.zeros(plant.n), f_meas=8.0, x_des=0.01, v_des=0.05,
                   a_des=0.2, f_des=10.0, base_force=np.zeros(2))
    caption = ("The situation: the arm at rest at the study's start pose (theta0), pressing on the surface with\n"
               "f_meas = 8 N where f_des = 10 N is wanted, the reference 1 cm ahead along the arc (x_des = 0.01 m,\n"
               "v_des = 0.05 m/s, a_des = 0.2 m/s2).")
    out = export_c(ctrl.function(), {"c": with_values(ctrl.params, sc.c), "p": with_values(
        plant.arm.layout.parameters, sc.p)}, args.dir, example,
        description=f"{args.controller.upper()}-C motion/force control law for the paper's 3R arm",
        example_caption=caption)
    print(f"wrote {out}; build the example with: make -C {out}")
    return 0


def _export_c_spatial(args) -> int:
    """``export-c --arm NAME | --urdf F --root L --tip L | --scenario NAME LAW DIR``: the spatial law's C export."""
    arm = None
    if args.urdf is not None:
        arm = _urdf_description(args).name
    elif args.root or args.tip or args.q0 or args.name:
        raise UsageError("--root, --tip, --q0 and --name go with --urdf")
    elif args.arm is not None:
        from .plant.arms import arm_description
        arm = arm_description(args.arm).name
    if arm is not None:
        from .plant.arms import is_planar
        if is_planar(arm):
            raise UsageError(f"arm {arm!r} is planar: `rnsfmu export-c {args.controller} DIR` exports its law")
    sc = select_scenario(arm, args.controller, args.scenario, args.scenarios_file)
    out = export_scenario(sc, args.dir, args.record_time, progress=True, say=lambda text: print(text, file=sys.stderr))
    print(f"wrote {out}; build the libraries and the timing program with: make -C {out}; time it with: "
          f"(cd {out} && ./timing)")
    return 0


def _add_diagram(p: argparse.ArgumentParser):
    p.add_argument("scenario", help="a scenario name (`rnsfmu list`) or an .ssp file")
    p.add_argument("--out", type=Path, default=None, help="the PNG to write (default: results/NAME_system.png; "
                                                           "with --mermaid: none unless --out is given)")
    p.add_argument("--mermaid", action="store_true", help="print the diagram as Mermaid text (for Markdown) only")
    p.add_argument("--scenarios-file", type=Path, default=None, help="a user scenarios file (TOML)")
    _add_build_dir(p)


def cmd_diagram(args) -> int:
    """The block diagram of a scenario's SSP system (or of an .ssp), drawn from its .ssd."""
    tmp = Path(tempfile.mkdtemp(prefix="rnsfmu-diagram-"))
    try:
        if args.scenario.endswith(".ssp"):
            ssp, name = Path(args.scenario), Path(args.scenario).stem
        else:
            s = load_scenario(args.scenario, scenarios_file=args.scenarios_file)
            fmu_dir = build_dir(args.build_dir) / "fmus"
            ensure_fmus(s, fmu_dir, say=say)
            ssp, name = pack(s, fmu_dir, tmp / "ssp"), s.name
        info = runner.load(ssp, tmp)
        if args.mermaid:
            print(diagram.mermaid(info))
            if args.out is None:                       # the Mermaid text only; a PNG too only with --out
                return 0
        out = args.out or Path(DEFAULT_OUT) / f"{name}_system.png"
        if out.is_dir():
            raise UsageError(f"--out {out} is a folder; give the PNG file to write")
        out_folder(out.parent)
        print(f"wrote {diagram.plot(info, out)}", file=sys.stderr if args.mermaid else sys.stdout)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _add_crosscheck(p: argparse.ArgumentParser):
    p.add_argument("--scenario", default="study1-rns", help="the system whose FMUs are recorded (default: study1-rns)")
    p.add_argument("--set", dest="assignments", action="append", default=[], metavar="NAME=VALUE",
                   help="run settings only (stop_time, sampling_period): FMU parameters stay at their defaults")
    p.add_argument("--out", type=Path, required=True, help="the folder of the cross-check tree")
    _add_build_dir(p)


def cmd_crosscheck(args) -> int:
    """Reference results of every FMU of a scenario in the FMI cross-check layout."""
    s = load_scenario(args.scenario, **_overrides(args.assignments))
    out_folder(args.out)
    fmu_dir = build_dir(args.build_dir) / "fmus"
    ensure_fmus(s, fmu_dir, say=say)
    for folder in crosscheck(s, args.out, fmu_dir, package_version()):
        print(f"wrote {folder}")
    return 0


def _add_bench(p: argparse.ArgumentParser):
    p.add_argument("--json", type=Path, help="also write the numbers to this JSON file")
    p.add_argument("--quick", action="store_true", help="few repeats (a smoke run; numbers are rough)")
    p.add_argument("--fmus", type=Path, default=None, help="FMU folder (built if needed; default: BUILD_DIR/fmus)")
    _add_build_dir(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--build", action="store_true",
                   help="time a build instead: the four FMUs of --arm (default: panda) from scratch in a temporary "
                        "folder, per FMU its C generation and compiles, per platform its compiler time")
    p.add_argument("--arm", default="panda", help="with --build: the arm (a named arm of `rnsfmu build --arm`)")
    p.add_argument("--platforms", metavar="LIST", help="with --build: as `rnsfmu build --platforms` (default: this "
                                                        "machine's)")


# The stage functions bench.run_bench calls, with how often (``_study_rows`` also inside ``_panda_study_rows``).
BENCH_STAGES = {"_law_rows": 2, "_plant_rows": 1, "_pinocchio_rows": 1, "_panda_rows": 1, "_study_rows": 2,
                "_panda_study_rows": 1}


def cmd_bench(args) -> int:
    """Time the laws, the plant step and a whole study by every route, side by side in one run."""
    if args.build:
        import json
        from .fmu.builder import BuildError
        try:
            rows = bench.build_rows(args.arm, args.platforms)
        except BuildError as exc:
            raise UsageError(str(exc)) from None
        bench.print_build_rows(rows)
        if args.json:
            args.json.write_text(json.dumps({"build": rows}, indent=2, default=str))
        return 0
    fmu_dir = args.fmus if args.fmus is not None else build_dir(args.build_dir) / "fmus"
    for name in ("study1-rns", "panda-rns"):                 # the FMUs first: their build is not timed
        ensure_fmus(load_scenario(name), fmu_dir, say=say, progress=not args.no_progress)
    # A bar over the bench's stages: each stage function of rnsfmu.bench is wrapped while it runs (one it no
    # longer has is not counted).
    saved = {n: getattr(bench, n) for n in BENCH_STAGES if callable(getattr(bench, n, None))}
    with Progress(sum(BENCH_STAGES[n] for n in saved), label="bench", enabled=not args.no_progress, delay=0.0,
                  unit="stage") as bar:
        done = 0

        def wrap(fn):
            def stage(*a, **kw):
                nonlocal done
                try:
                    return fn(*a, **kw)
                finally:
                    done += 1
                    bar.update(done)
            return stage
        try:
            for n, fn in saved.items():
                setattr(bench, n, wrap(fn))
            bench.run_bench(quick=args.quick, json_path=args.json, fmu_dir=fmu_dir)
        finally:
            for n, fn in saved.items():
                setattr(bench, n, fn)
    return 0


def _add_sweep(p: argparse.ArgumentParser):
    sweep.add_arguments(p)


def cmd_sweep(args) -> int:
    """Model-uncertainty sweep on Dask (rnsfmu.sweep)."""
    return sweep.cmd_sweep(args)


def _add_sweep_report(p: argparse.ArgumentParser):
    sweep_report.add_arguments(p)


def cmd_sweep_report(args) -> int:
    """Degradation curves and the table of a sweep (rnsfmu.sweep_report)."""
    return sweep_report.cmd_sweep_report(args)


def _add_analyze(p: argparse.ArgumentParser):
    analysis.add_analyze_arguments(p)


def cmd_analyze(args) -> int:
    """Linear analysis of the sampled closed loop (python-control): modes along the path, stability maps."""
    return analysis.cmd_analyze(args)


def _add_robot(p: argparse.ArgumentParser):
    robot.add_arguments(p)


def cmd_robot(args) -> int:
    """A spatial scenario in libfranka's 1 kHz torque loop: a robot (--host) or franka-sim (--sim)."""
    return robot.cmd(args)


SUBCOMMANDS: dict[str, tuple[Callable, Callable, str]] = {
    "list": (_add_list, cmd_list, "list the scenarios (planar and spatial) with their descriptions"),
    "params": (_add_params, cmd_params, "list every name --set accepts for a scenario: unit, default, description"),
    "run": (_add_run, cmd_run, "run one scenario, write its CSV, metrics JSON and .meta.json (units, provenance)"),
    "report": (_add_report, cmd_report, "run all scenarios, print the comparison table, write the plots"),
    "build": (_add_build, cmd_build, "build the FMUs (plant, RNS-C, OS-C, trajectory) and the scenarios' .ssp"),
    "crosscheck": (_add_crosscheck, cmd_crosscheck, "reference results of the FMUs in the FMI cross-check layout"),
    "diagram": (_add_diagram, cmd_diagram, "the block diagram of a scenario's SSP system (PNG, Mermaid)"),
    "export-c": (_add_export_c, cmd_export_c, "export a control law as plain C for an embedded target"),
    "bench": (_add_bench, cmd_bench, "benchmark the laws and the co-simulation against the alternatives"),
    "analyze": (_add_analyze, cmd_analyze, "linear analysis: closed-loop modes along the path, stability limits"),
    "sweep": (_add_sweep, cmd_sweep, "model-uncertainty sweep on Dask: many runs with perturbed parameters, one table"),
    "sweep-report": (_add_sweep_report, cmd_sweep_report, "degradation curves (PNG) and table of a sweep's folder"),
    "robot": (_add_robot, cmd_robot, "a spatial scenario in libfranka's 1 kHz torque loop on a robot or franka-sim "
              "(docs/robot.md)"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rnsfmu", description="RNS-C / OS-C motion/force control: "
                                     "reference simulation, FMUs, reports",
                                     epilog="What can I run? `rnsfmu list`. What can I set? `rnsfmu params SCENARIO` "
                                     "(every name of `--set NAME=VALUE`). FMUs are built once into the build folder "
                                     "(--build-dir, $RNSFMU_BUILD_DIR, default ~/.cache/rnsfmu) and reused.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (add, handler, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        add(p)
        p.set_defaults(handler=handler)
    return parser


_UNKNOWN = re.compile(r"^unknown (scenario|parameter) ('(?:[^'\\]|\\.)*'|\"(?:[^\"\\]|\\.)*\"); valid")


def _suggest(exc, args) -> str:
    """The one-line message of ``exc``; for a mistyped scenario or ``--set`` name (the resolver's "unknown scenario
    'X'; valid: <every name>") the closest names (difflib) and the command that lists them all instead of the
    list (thousands of characters)."""
    text = one_line(exc)
    m = _UNKNOWN.match(text)
    if m is None:
        return text
    what, name = m.group(1), ast.literal_eval(m.group(2))
    sfile = getattr(args, "scenarios_file", None)
    try:
        if what == "scenario":
            from .scenarios import scenario_names
            names, where = scenario_names(scenarios_file=sfile), "`rnsfmu list` lists them all"
        else:
            scenario = getattr(args, "scenario", None)
            if not isinstance(scenario, str):
                return text
            rows = settable(scenario, sfile)
            names = [n for r in rows for n in (r.name, *r.aliases)]
            where = f"`rnsfmu params {scenario}` lists every name"
    except Exception:  # noqa: BLE001 - the suggestion is a courtesy: the plain message then
        return text
    close = difflib.get_close_matches(str(name), names, n=4, cutoff=0.6)
    return f"unknown {what} {name!r}" + (f"; did you mean {', '.join(close)}?" if close else "") + f" ({where})"


def _terminate(signum, frame):
    """SIGTERM unwinds like Ctrl-C, so every temporary folder is removed on the way out."""
    raise SystemExit(128 + signum)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(args.handler(args) or 0)
    except (ScenarioError, DescriptionError, UsageError, SSPError) as exc:
        print(f"rnsfmu: error: {_suggest(exc, args)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rnsfmu: interrupted", file=sys.stderr)
        return 130
    except SystemExit as exc:
        if exc.code == 128 + signal.SIGTERM:
            print("rnsfmu: terminated (SIGTERM)", file=sys.stderr)
        raise
    except Exception as exc:  # noqa: BLE001 - a bug of ours: one line, the traceback on request
        if os.environ.get("RNSFMU_DEBUG"):
            raise
        print(f"rnsfmu: internal error: {type(exc).__name__}: {one_line(exc)} (set RNSFMU_DEBUG=1 for the "
              f"traceback)", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
