"""The ``rnsfmu`` command line.

Subcommands (one function pair each: ``_add_NAME(parser)`` and ``cmd_NAME(args) -> exit code``,
listed in ``SUBCOMMANDS``; each imports its module only when it runs):

* ``rnsfmu run SCENARIO|FILE.ssp [--engine fmpy|libcosim|reference] [--out DIR] [--delay]
  [--set NAME=VALUE ...] [--scenarios-file FILE.toml]`` writes DIR/NAME.csv (the recorded table) and
  DIR/NAME.json (the metrics);
* ``rnsfmu report [--engine ENGINE] [--out DIR]`` runs every planar scenario, prints one table
  beside the paper's figures and writes the plots like Figs. 4-8; ``--spatial`` (or panda-* names in
  ``--scenarios``) the spatial study, ``--sampling``, ``--m0-sweep`` its extra runs;
* ``rnsfmu build [--arm NAME | --urdf FILE --root LINK --tip LINK]``, ``export-c``, ``bench``, ``analyze``:
  the FMUs (planar, or of a spatial arm), the C export, the benchmark, the linear analysis.

Engines: ``ENGINES`` maps a name to ``fn(scenario, out_dir, delay=..., progress=...) -> Table``:
``fmpy`` (default; the scenario's .ssp on the project's fmpy runner, Gauss-Seidel or Jacobi with
``--delay``), ``libcosim`` (the same .ssp; always Jacobi, so always the one-sample delay) and
``reference`` (the reference simulation, no FMUs).

Exit codes: 0 ok; 1 an unstable run (after writing the rows it has); 2 a usage error (unknown
scenario, bad --set, ...), printed as one line on stderr.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Callable

from .plant.description import DescriptionError

DEFAULT_OUT = "results"


# ------------------------------------------------------------------ engines

def _reference_engine(scenario, out_dir=None, **opts):
    from .engines import run_reference
    return run_reference(scenario, out_dir, **opts)


def _fmpy_engine(scenario, out_dir=None, delay=False, progress=True):
    """The .ssp of the scenario on fmpy: Gauss-Seidel, or Jacobi with the one-sample delay."""
    from .engines import run_fmpy
    return run_fmpy(scenario, out_dir, delay=delay, progress=progress)


def _libcosim_engine(scenario, out_dir=None, delay=True, progress=True):
    """The .ssp of the scenario on libcosim (Jacobi: always the one-sample delay)."""
    from .engines import run_libcosim
    return run_libcosim(scenario, out_dir, delay=True, progress=progress)


ENGINES: dict[str, Callable] = {"reference": _reference_engine, "fmpy": _fmpy_engine, "libcosim": _libcosim_engine}
DEFAULT_ENGINE = "fmpy"
ALWAYS_DELAYED = {"libcosim"}      # engines that step all components in parallel


# ------------------------------------------------------------------ helpers

class UsageError(Exception):
    pass


def _overrides(assignments) -> dict:
    from .scenarios import parse_assignment
    out = {}
    for text in assignments or []:
        name, value = parse_assignment(text)
        out[name] = value
    return out


def _load(name, assignments, delay=False):
    from .scenarios import load_scenario
    ov = _overrides(assignments)
    if delay:
        ov["delay"] = True
    return load_scenario(name, **ov)


def execute(scenario, engine: str, out_dir: Path, progress: bool = True, write: bool = True, delay: bool = False):
    """Run one scenario; write CSV + JSON. Returns (table, metrics, error message, seconds)."""
    from .engines import file_scenario, metrics as figures, to_table
    from .metrics import write_json
    from .refsim import UnstableRun
    from .ssp import SSPRunError
    fn = ENGINES[engine]
    out_dir = Path(out_dir)
    is_file = isinstance(scenario, (str, Path))
    name = Path(scenario).stem if is_file else scenario.name
    t0 = time.perf_counter()
    try:
        if is_file:
            table = fn(scenario, out_dir, delay=delay or engine in ALWAYS_DELAYED, progress=progress)
        else:
            table = fn(scenario, out_dir, delay=scenario.delay, progress=progress)
    except (UnstableRun, SSPRunError) as exc:
        partial = getattr(exc, "table", None)
        if partial is None and getattr(exc, "partial", None) is not None:
            partial = to_table(exc.partial, None if is_file else scenario)
        if write and partial is not None:
            partial.write_csv(out_dir / f"{name}.csv")
        return partial, {}, str(exc), time.perf_counter() - t0
    seconds = time.perf_counter() - t0
    if is_file:
        spatial = any(c.startswith("path.") for c in table.raw.columns)
        metrics = figures(table, file_scenario(table.raw) if spatial else None)
    else:
        metrics = figures(table, scenario)
    if write:
        table.write_csv(out_dir / f"{name}.csv")
        write_json(metrics, out_dir / f"{name}.json")
    return table, metrics, "", seconds


# ------------------------------------------------------------------ run

def _add_run(p: argparse.ArgumentParser):
    p.add_argument("scenario", help="scenario name (see scenarios.toml) or an .ssp file")
    _add_engine(p)
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    p.add_argument("--delay", action="store_true", help="one-sample delay (Jacobi) instead of Gauss-Seidel")
    p.add_argument("--set", dest="assignments", action="append", metavar="NAME=VALUE",
                   help="override a scenario entry or parameter by name (repeatable)")
    p.add_argument("--scenarios-file", type=Path, metavar="FILE.toml",
                   help="also read the [scenarios.NAME] tables of this file (its own [defaults] / [spatial_defaults] "
                        "if it has them; an arm may be a URDF: arm = { urdf, root, tip, name, q0 })")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def cmd_run(args) -> int:
    from .scenarios import load_scenario
    delay = args.delay or args.engine in ALWAYS_DELAYED
    if args.scenario.endswith(".ssp"):
        if args.engine == "reference" or args.assignments or args.scenarios_file:
            raise UsageError("an .ssp file runs as it is on --engine fmpy or libcosim (no --set, no --scenarios-file)")
        scenario, name = args.scenario, Path(args.scenario).stem
    else:
        ov = _overrides(args.assignments)
        if delay:
            ov["delay"] = True
        scenario = load_scenario(args.scenario, scenarios_file=args.scenarios_file, **ov)
        name = scenario.name
    _, metrics, error, seconds = execute(scenario, args.engine, Path(args.out), progress=not args.no_progress,
                                         delay=delay)
    out = Path(args.out)
    if error:
        print(f"rnsfmu: error: {one_line(error)} (rows so far written to {out / (name + '.csv')})", file=sys.stderr)
        return 1
    width = max(map(len, metrics))
    for k, v in metrics.items():
        print(f"{k.ljust(width)}  {v:.6g}")
    print(f"wrote {out / (name + '.csv')} and .json ({seconds:.1f} s)")
    return 0


# ------------------------------------------------------------------ report

def _add_report(p: argparse.ArgumentParser):
    _add_engine(p)
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    p.add_argument("--delay", action="store_true", help="one-sample delay (Jacobi) in every run")
    p.add_argument("--set", dest="assignments", action="append", metavar="NAME=VALUE",
                   help="override applied to every scenario (repeatable)")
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
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")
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
    from .report import Run, format_table, plot_all
    from .scenarios import scenario_family, scenario_names
    from .spatial_report import format_m0_table, format_spatial_table, m0_scenarios, plot_m0, plot_spatial
    from .spatial_report import spatial_scenario
    names = list(args.scenarios or [])
    if args.spatial:
        names += [n for n in scenario_names("spatial") if n not in names]
    if not names and args.m0_sweep is None:
        names = scenario_names("planar")
    for n in names:
        if n not in scenario_names():
            raise UsageError(f"unknown scenario {n!r}; valid: {', '.join(scenario_names())}")
    delay = args.delay or args.engine in ALWAYS_DELAYED
    ov = _overrides(args.assignments)
    if delay:
        ov["delay"] = True
    planar = {n: _load(n, args.assignments, delay) for n in names if scenario_family(n) == "planar"}
    spatial = {}                                   # all errors before any run
    for n in (n for n in names if scenario_family(n) == "spatial"):
        for period in args.sampling or [None]:
            sc = spatial_scenario(n, ov, period)
            spatial[sc.name] = sc
    sweep = {}
    if args.m0_sweep is not None:
        periods = args.sampling or [spatial_scenario(args.m0_scenario, ov).sampling_period]
        sweep = m0_scenarios(args.m0_sweep, periods, args.m0_scenario, ov)

    def run_all(scenarios):
        runs = {}
        for name, sc in scenarios.items():
            table, metrics, error, seconds = execute(sc, args.engine, Path(args.out), progress=not args.no_progress)
            runs[name] = Run(sc, None if error else table, metrics, error, seconds)
        return runs
    paths, failed = [], False
    for family, scenarios in (("planar", planar), ("spatial", spatial), ("m0", sweep)):
        if not scenarios:
            continue
        runs = run_all(scenarios)
        failed |= any(r.error for r in runs.values())
        if family == "planar":
            print(format_table(runs, args.engine))
        elif family == "spatial":
            print(format_spatial_table(runs, args.engine))
        else:
            print(format_m0_table(runs, args.engine))
        print()
        if not args.no_plots:
            plot = {"planar": plot_all, "spatial": plot_spatial, "m0": plot_m0}[family]
            paths += plot(runs, Path(args.out))
    if paths:
        print(f"plots: {', '.join(str(p) for p in paths)}")
    return 1 if failed else 0


# ------------------------------------------------------------------ parser

def _add_engine(p):
    p.add_argument("--engine", choices=sorted(ENGINES), default=DEFAULT_ENGINE,
                   help=f"simulation engine (default: {DEFAULT_ENGINE}; libcosim always has the one-sample delay)")


def _add_build(p: argparse.ArgumentParser):
    p.add_argument("--out", type=Path, default=Path("build"),
                   help="build folder: the FMUs go to OUT/fmus, the scenarios' .ssp archives to OUT/ssp (default: build)")
    arm = p.add_mutually_exclusive_group()
    arm.add_argument("--arm", help="the FMUs of a known spatial arm (panda) and its scenarios' .ssp; "
                                   "default: the planar FMUs of the paper's arm and its scenarios")
    arm.add_argument("--urdf", type=Path, help="the FMUs of the serial chain --root .. --tip of this URDF file")
    p.add_argument("--root", help="with --urdf: the chain's root (base) link")
    p.add_argument("--tip", help="with --urdf: the chain's tip link (the TCP frame)")
    p.add_argument("--q0", help="with --urdf: the start pose, comma-separated joint angles [rad] (default: zeros)")
    p.add_argument("--name", help="with --urdf: the arm's name in the FMU names (default: the URDF robot's)")
    p.add_argument("--platforms", metavar="LIST",
                   help="comma-separated FMI 2.0 platforms to build binaries for: linux64, win64, darwin64 "
                        "(x86_64 + arm64 in one universal file), or 'all' (default: all that this machine can "
                        "build, said on stderr; win64 and darwin64 need the cross compiler: pip install "
                        "'rnsfmu[cross]')")
    _add_build_dir_to_build(p)


def _urdf_description(args):
    """The arm of ``--urdf FILE --root LINK --tip LINK [--q0 ...] [--name NAME]`` (``plant.arms.urdf_arm``)."""
    from .plant.arms import arm_description, urdf_arm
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
    from .engines import pack
    from .fmu import builder
    from .scenarios import load_scenario, scenario_names
    t0 = time.perf_counter()
    fmu_dir = args.out / "fmus"
    try:
        asked = builder.parse_platforms(getattr(args, "platforms", None))
    except builder.BuildError as exc:
        raise UsageError(str(exc)) from None
    platforms = [p for p in asked if builder.toolchain(p) is not None]
    skipped = [p for p in asked if p not in platforms]
    print("platforms: " + ", ".join(f"{p} ({builder.toolchain(p).name})" for p in platforms)
          + "".join(f"; {p} skipped: {builder.MISSING_HINT[p]}" for p in skipped), file=sys.stderr)
    if not platforms:
        raise UsageError(f"none of the platforms {', '.join(asked)} can be built on this machine")

    def say(name):
        print(f"building {name}", file=sys.stderr)
    paths = []
    with builder.using_platforms(platforms):   # build_fmu's default, for build_all / build_arm
        if args.urdf is not None or args.arm is not None:
            from .fmu.spatial_models import build_arm
            from .plant.arms import arm_description
            desc = _urdf_description(args) if args.urdf is not None else arm_description(args.arm)
            if desc.plane is not None:
                raise UsageError(f"arm {desc.name!r} is planar: `rnsfmu build` without --arm builds its FMUs")
            if desc.n < 6:
                raise UsageError(f"arm {desc.name!r} has {desc.n} joints: the 6-D pose task needs at least 6")
            paths += list(build_arm(desc, fmu_dir, name=desc.name, progress=say).values())
            if args.arm is not None:
                names = [n for n in scenario_names("spatial") if load_scenario(n).arm == args.arm]
                paths += [pack(load_scenario(n), fmu_dir, args.out / "ssp") for n in names]
        else:
            from .fmu.models import build_all
            paths += list(build_all(fmu_dir, progress=say).values())
            paths += [pack(load_scenario(n), fmu_dir, args.out / "ssp") for n in scenario_names("planar")]
    for path in paths:
        print(path)
    print(f"{len(paths)} files in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


def _add_export_c(p: argparse.ArgumentParser):
    p.add_argument("controller", choices=["rns", "os"], help="the control law to export")
    p.add_argument("dir", type=Path, help="output folder (created)")


def cmd_export_c(args) -> int:
    """Write the law as plain C (CasADi-generated source, header, example main.c, Makefile)."""
    import dataclasses
    import numpy as np
    from .controller import Controller
    from .fmu.export_c import export_c
    from .scenarios import load_scenario, plant_system
    plant = plant_system()
    ctrl = Controller(plant.arm, args.controller)
    sc = load_scenario(f"study1-{args.controller}")        # defaults: the study's parameters

    def with_values(params, values):
        return [dataclasses.replace(p, value=float(v)) for p, v in zip(params, values)]

    example = dict(theta=sc.theta0, theta_dot=np.zeros(plant.n), f_meas=0.0, x_des=0.0, v_des=0.0,
                   a_des=0.0, f_des=0.0, base_force=np.zeros(2))
    out = export_c(ctrl.function(), {"c": with_values(ctrl.params, sc.c), "p": with_values(
        plant.arm.layout.parameters, sc.p)}, args.dir, example,
        description=f"{args.controller.upper()}-C motion/force control law for the paper's 3R arm")
    print(f"wrote {out}; build the example with: make -C {out}")
    return 0


def _add_bench(p: argparse.ArgumentParser):
    p.add_argument("--json", type=Path, help="also write the numbers to this JSON file")
    p.add_argument("--quick", action="store_true", help="few repeats (a smoke run; numbers are rough)")
    p.add_argument("--fmus", type=Path, default=Path("build") / "fmus", help="FMU folder (built if needed)")


def cmd_bench(args) -> int:
    """Time the laws, the plant step and a whole study by every route, side by side in one run."""
    from .bench import run_bench
    run_bench(quick=args.quick, json_path=args.json, fmu_dir=args.fmus)
    return 0


def _add_analyze(p: argparse.ArgumentParser):
    from .analysis import add_analyze_arguments
    add_analyze_arguments(p)


def cmd_analyze(args) -> int:
    """Linear analysis of the sampled closed loop (python-control): modes along the path, stability maps."""
    from .analysis import cmd_analyze as run
    return run(args)


SUBCOMMANDS: dict[str, tuple[Callable, Callable, str]] = {
    "run": (_add_run, cmd_run, "run one scenario, write its CSV and metrics JSON"),
    "report": (_add_report, cmd_report, "run all scenarios, print the comparison table, write the plots"),
    "build": (_add_build, cmd_build, "build the FMUs (plant, RNS-C, OS-C, trajectory) and the scenarios' .ssp"),
    "export-c": (_add_export_c, cmd_export_c, "export a control law as plain C for an embedded target"),
    "bench": (_add_bench, cmd_bench, "benchmark the laws and the co-simulation against the alternatives"),
    "analyze": (_add_analyze, cmd_analyze, "linear analysis: closed-loop modes along the path, stability limits"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rnsfmu", description="RNS-C / OS-C motion/force control: "
                                     "reference simulation, FMUs, reports")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (add, handler, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        add(p)
        p.set_defaults(handler=handler)
    return parser


def one_line(text) -> str:
    """A message on one line (an FMU's log lines joined with ' | ')."""
    return " | ".join(ln.strip() for ln in str(text).splitlines() if ln.strip())


def _terminate(signum, frame):
    """SIGTERM unwinds like Ctrl-C, so every temporary folder is removed on the way out."""
    raise SystemExit(128 + signum)


def main(argv=None) -> int:
    import os
    import signal
    parser = build_parser()
    args = parser.parse_args(argv)
    from .scenarios import ScenarioError
    from .ssp import SSPError
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(args.handler(args) or 0)
    except (ScenarioError, DescriptionError, UsageError, SSPError) as exc:
        print(f"rnsfmu: error: {one_line(exc)}", file=sys.stderr)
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
