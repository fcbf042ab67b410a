"""The named scenarios of the studies, read from ``scenarios.toml`` and resolved into numbers.

``load_scenario(name, **overrides)`` returns a frozen :class:`Scenario` holding every
parameter as a named numeric vector: the plant's ``q`` (arm then surface parameters,
``PlantSystem.names``), the controller's ``c`` (``controller_parameters(kind)``), the
trajectory's ``w`` (``trajectory_parameters(n_waypoints)``), the initial state ``x0`` and the
timing. It is the one place the reference simulation, the FMU parameter sets and the SSP
files read a scenario from.

Resolution rules (documented in the TOML file too):

* ``[scenarios.NAME]`` overrides ``[defaults]`` key by key (sub-tables merged key by key);
* the surface centre defaults to the point one radius above (bowl) / below (dome) the EE at
  ``theta0``; the controller's ``surface.*`` (centre, radius, convex) follow the plant's and
  its ``surface.origin_angle`` is the angle of (EE(theta0) - centre), unless given in
  ``[controller_parameters]``; ``traj.radius`` follows the plant's ``surface.radius``;
* the controller's model parameters ``p`` are the plant's arm parameters ``q[:arm_np]``.

A user's scenarios file (``load_scenario(name, scenarios_file=FILE)``, ``rnsfmu run --scenarios-file``) adds its
``[scenarios.NAME]`` tables to (or in place of) the built-in ones, with its own ``[defaults]`` /
``[spatial_defaults]`` if it has them; a spatial scenario there may name its arm by a URDF,
``arm = { urdf = FILE, root = LINK, tip = LINK, name = NAME, q0 = [...] }`` (``plant.arms.urdf_arm``; FILE
relative to the scenarios file).

Override names (keyword arguments or ``--set NAME=VALUE``; ``__`` may stand for ``.``):
the settings (``SETTINGS``), a plant parameter (``base.mass``, ``surface.stiffness`` ...), a
controller parameter (``kp``, ``k_null``, ``fb_mode`` ...), a trajectory entry
(``waypoints_deg``, ``durations``, ``f_peak`` ... or ``traj.waypoint1`` ... in SI). Names in
both the plant and the controller (``surface.radius`` ...) set the plant's (the controller
follows); prefix ``controller.`` or ``plant.`` to address one side only. ``model.NAME`` (NAME an arm parameter,
``link2.mass``, ``base.mass`` ...) sets the controller's own model of the arm only (a ``[scenarios.NAME.model]``
table in the file): the plant keeps the true value, the controller's FMU gets the other (model error).
"""
from __future__ import annotations

import copy
import functools
import math
import os
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .controller.laws import KINDS, controller_parameters
from .controller.trajectory import check_vector, first_segment_end, trajectory_parameters
from .plant import PlantSystem, paper_arm
from .plant.description import DescriptionError, read_limited
from .plant.parameters import check_values
from .family import entry_family, get as get_family
from .ssp.archive import NAME_RULE, is_safe_name


class ScenarioError(ValueError):
    """A scenario name, parameter name or value that cannot be used; the message lists the valid ones."""


SETTINGS = ("description", "arm", "controller", "stop_time", "sampling_period", "substep", "delay",
            "theta0_deg", "theta_dot0", "theta_dot0_a")
TRAJECTORY_KEYS = ("waypoints_deg", "waypoints", "durations", "radius", "f_peak", "t_ramp", "t_start")
THETA_DOT0_RULES = ("zero", "jacobian_nullspace")
ARMS = ("paper3r",)
REL_TOL = 1e-9
MAX_SAMPLES = 2_000_000             # largest run (sampling periods) a scenario may ask for: the result
                                    # table holds one row per sample (~0.5 GB at 2e6 rows)
SINGULAR_SV = 1e-3                  # smallest / largest singular value of the EE Jacobian at theta0
MIN_SUBSTEP = 1e-7                  # s, the plant FMU's declared minimum of `substep`


@functools.lru_cache(maxsize=None)
def _raw_file() -> dict:
    path = resources.files("rnsfmu").joinpath("scenarios.toml")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"{path}: not a readable TOML file: {exc}") from None
    if not isinstance(data.get("defaults"), dict) or not isinstance(data.get("scenarios"), dict) or not all(
            isinstance(v, dict) for v in data["scenarios"].values()):
        raise ScenarioError(f"{path}: needs a [defaults] table and [scenarios.NAME] tables")
    check_scenario_names(data["scenarios"], path)
    return data


MAX_SCENARIOS_FILE_BYTES = 16 * 2 ** 20      # a scenarios file (the built-in one is ~20 kB)


def check_scenario_names(names, where) -> None:
    """Scenario names name files (NAME.csv, NAME.json, NAME.ssp ...): the rule of component names
    (``ssp.archive.is_safe_name``: letters, digits, '_', '-'), checked when a scenarios file is read."""
    for name in names:
        if not is_safe_name(name):
            raise ScenarioError(f"{where}: scenario name {name!r} is not allowed: use {NAME_RULE} (it names the "
                                f"run's files)")


def _user_file(path) -> dict:
    """A user's scenarios file: its [scenarios.NAME] tables and, if it has them, its own [defaults] /
    [spatial_defaults]. A URDF arm's ``urdf`` path (``~`` and ``$VAR`` expanded) is relative to the file.
    Read and checked once per file version (``_parsed_user_file``, keyed by the file's identity and mtime; like
    ``_raw_file``'s, the document is shared: callers copy before they change it, as ``merge`` does)."""
    path = Path(path)
    try:
        st = path.stat()
    except OSError as exc:
        raise ScenarioError(f"{path}: not a readable TOML file: {exc.strerror or exc}") from None
    return _parsed_user_file(str(path), os.getcwd(), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _parsed_user_file(path: str, *identity) -> dict:
    del identity                 # part of the cache key only: an edited file is read again
    path = Path(path)
    try:
        text = read_limited(path, MAX_SCENARIOS_FILE_BYTES, "scenarios file").decode("utf-8")
        data = tomllib.loads(text)
    except DescriptionError as exc:
        raise ScenarioError(str(exc)) from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"{path}: not a readable TOML file: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{path}: not a readable TOML file: nested too deeply") from None
    tables = [data.get(k) for k in ("defaults", "spatial_defaults") if k in data]
    if not isinstance(data.get("scenarios"), dict) or not all(
            isinstance(v, dict) for v in list(data["scenarios"].values()) + tables):
        raise ScenarioError(f"{path}: needs [scenarios.NAME] tables (and [defaults], [spatial_defaults] only as tables)")
    for table in list(data["scenarios"].values()) + tables:
        arm = table.get("arm")
        if isinstance(arm, dict) and isinstance(arm.get("urdf"), str):
            arm["urdf"] = str(path.parent / os.path.expanduser(os.path.expandvars(arm["urdf"])))
    check_scenario_names(data["scenarios"], path)
    return data


def scenario_tables(scenarios_file=None) -> dict:
    """scenarios.toml, with the [scenarios.NAME] of ``scenarios_file`` next to (or in place of) its own."""
    data = _raw_file()
    if scenarios_file is None:
        return data
    user = _user_file(scenarios_file)
    out = {**data, **{k: user[k] for k in ("defaults", "spatial_defaults") if k in user}}
    out["scenarios"] = {**data["scenarios"], **user["scenarios"]}
    return out


def scenario_names(family: str | None = None, scenarios_file=None) -> list[str]:
    """Every scenario of scenarios.toml (and of ``scenarios_file``), or those of one family (``rnsfmu.family``)."""
    names = list(scenario_tables(scenarios_file)["scenarios"])
    if family is None:
        return names
    return [n for n in names if scenario_family(n, scenarios_file) == family]


def scenario_family(name: str, scenarios_file=None) -> str:
    """The family of the scenario (no resolution): ``family.entry_family`` of its table ("planar" or "spatial" by
    its arm, "flex" for ``family = "flex"``: the planar arm on a flexible base)."""
    data = scenario_tables(scenarios_file)
    raw = data["scenarios"].get(name)
    if raw is None:
        raise ScenarioError(f"unknown scenario {name!r}; valid: {', '.join(data['scenarios'])}")
    try:
        return entry_family(raw, data["defaults"].get("arm", "paper3r"))
    except DescriptionError as exc:
        raise ScenarioError(f"scenario {name!r}: {exc}") from None


@functools.lru_cache(maxsize=None)
def plant_system(arm: str = "paper3r") -> PlantSystem:
    if arm not in ARMS:
        raise ScenarioError(f"unknown arm {arm!r}; valid: {', '.join(ARMS)}")
    return PlantSystem(paper_arm())


def merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def number(value, what: str) -> float:
    if isinstance(value, bool):
        return float(value)
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(f"{what}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ScenarioError(f"{what}: expected a finite number, got {value!r}")
    return v


def numbers(value, what: str, n: int | None = None) -> np.ndarray:
    if isinstance(value, str):
        value = [s for s in value.replace("[", "").replace("]", "").split(",") if s.strip()]
    try:
        items = list(value)
    except TypeError:
        items = [value]
    arr = np.array([number(v, what) for v in items])
    if n is not None and arr.size != n:
        raise ScenarioError(f"{what}: expected {n} values, got {arr.size} ({value!r})")
    return arr


def boolean(value, what: str) -> bool:
    if isinstance(value, str):
        low = value.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ScenarioError(f"{what}: expected true/false, got {value!r}")
    return bool(value)


def readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Scenario:
    """A fully resolved scenario: every number the simulation needs, with names."""

    name: str
    description: str
    arm: str
    controller: str                 # "rns" | "os"
    delay: bool
    stop_time: float                # s
    sampling_period: float          # s
    substep: float                  # s
    n_samples: int                  # stop_time / sampling_period (the run records n_samples + 1 rows)
    n_substeps: int                 # sampling_period / substep
    theta0: np.ndarray              # rad
    theta_dot0: np.ndarray          # rad/s
    plant_names: tuple[str, ...]
    q: np.ndarray                   # plant parameter vector (arm, then surface)
    arm_np: int                     # p = q[:arm_np] (the arm part; also the controller's model)
    controller_names: tuple[str, ...]
    c: np.ndarray                   # controller parameter vector
    n_waypoints: int
    trajectory_names: tuple[str, ...]
    w: np.ndarray                   # trajectory parameter vector
    family: str = "planar"          # "planar" (the paper's studies) or "spatial" (rnsfmu.families.spatial.scenarios)
    n_segments: int = 0             # spatial: slots of the path (``w`` is ``path_parameters(n_segments)``)
    model: np.ndarray | None = None  # the controller's arm model when it differs from the plant's arm
    settings: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))  # the merged TOML entries

    @property
    def x0(self) -> np.ndarray:
        return readonly(np.concatenate([self.theta0, self.theta_dot0]))

    @property
    def p(self) -> np.ndarray:
        """The controller's model of the arm: the plant's arm parameters unless ``model`` overrides them."""
        return readonly(self.q[:self.arm_np] if self.model is None else self.model)

    @property
    def half_cycle_time(self) -> float:
        """End of the first spline segment (t_start + duration1): where the EE pauses in study 1."""
        return first_segment_end(self.w, self.n_waypoints)

    def value(self, name: str) -> float:
        """One parameter by name: ``plant.NAME``, ``controller.NAME``, ``traj.NAME`` or an unambiguous NAME."""
        for prefix, names, vec in (("plant.", self.plant_names, self.q), ("controller.", self.controller_names,
                                                                           self.c), ("", self.trajectory_names,
                                                                                     self.w)):
            key = name[len(prefix):] if prefix and name.startswith(prefix) else name
            if key in names:
                return float(vec[names.index(key)])
        raise ScenarioError(f"scenario {self.name!r} has no parameter {name!r}")

    def fmu_values(self) -> dict[str, dict[str, float]]:
        """The FMU parameter values of the plant ({model, theta0[k], theta_dot0[k], substep}), the controller
        ({its parameters, the arm model p}) and the reference ({its parameters}), by FMU variable name."""
        plant = dict(zip(self.plant_names, map(float, self.q)))
        plant.update({f"theta0[{k + 1}]": float(v) for k, v in enumerate(self.theta0)})
        plant.update({f"theta_dot0[{k + 1}]": float(v) for k, v in enumerate(self.theta_dot0)})
        plant["substep"] = float(self.substep)
        controller = dict(zip(self.controller_names, map(float, self.c)))
        controller.update(zip(self.plant_names[:self.arm_np], map(float, self.p)))
        return {"plant": plant, "controller": controller,
                "reference": dict(zip(self.trajectory_names, map(float, self.w)))}

    def parameters(self) -> dict[str, dict[str, float]]:
        """All parameters, by section: {'plant': {...}, 'controller': {...}, 'trajectory': {...}, 'initial': {...}}."""
        n = len(self.theta0)
        initial = {f"theta0[{i + 1}]": float(v) for i, v in enumerate(self.theta0)}
        initial.update({f"theta_dot0[{i + 1}]": float(v) for i, v in enumerate(self.theta_dot0)})
        assert len(initial) == 2 * n
        return {
            "plant": dict(zip(self.plant_names, map(float, self.q))),
            "controller": dict(zip(self.controller_names, map(float, self.c))),
            "trajectory": dict(zip(self.trajectory_names, map(float, self.w))),
            "initial": initial,
            "simulation": {"stop_time": self.stop_time, "sampling_period": self.sampling_period,
                           "substep": self.substep, "delay": float(self.delay)},
        }


def _valid_names_message(kind: str, plant: PlantSystem, n_waypoints: int) -> str:
    ctrl = [p.name for p in controller_parameters(kind)]
    traj = [p.name for p in trajectory_parameters(n_waypoints)]
    return (f"settings: {', '.join(SETTINGS)}; trajectory: {', '.join(TRAJECTORY_KEYS)}, {', '.join(traj)}; "
            f"{kind} controller: {', '.join(ctrl)}; plant: {', '.join(plant.names)}; "
            f"model.NAME for: {', '.join(plant.names[:plant.arm.np])}")


def apply_overrides(raw: dict, overrides: dict) -> dict:
    raw = copy.deepcopy(raw)
    for sub in ("controller_parameters", "trajectory", "plant", "model"):
        raw.setdefault(sub, {})
    items = {k.replace("__", "."): v for k, v in overrides.items()}
    if "controller" in items:                       # the kind decides which names are valid
        raw["controller"] = items.pop("controller")
    kind = raw.get("controller")
    if kind not in KINDS:
        raise ScenarioError(f"unknown controller {kind!r}; valid: {', '.join(KINDS)}")
    plant = plant_system(raw.get("arm", "paper3r"))
    ctrl_names = [p.name for p in controller_parameters(kind)]
    n_wp = _n_waypoints(raw["trajectory"])
    traj_names = [p.name for p in trajectory_parameters(n_wp)]
    for key, value in items.items():
        if key in SETTINGS:
            raw[key] = value
        elif key.startswith("model.") and key[len("model."):] in plant.names[:plant.arm.np]:
            raw["model"][key[len("model."):]] = value
        elif key.startswith("controller.") and key[len("controller."):] in ctrl_names:
            raw["controller_parameters"][key[len("controller."):]] = value
        elif key.startswith("plant.") and key[len("plant."):] in plant.names:
            raw["plant"][key[len("plant."):]] = value
        elif key in TRAJECTORY_KEYS or key in traj_names or (key.startswith("traj.") and
                                                               key[len("traj."):] in TRAJECTORY_KEYS):
            key = key[len("traj."):] if key[len("traj."):] in TRAJECTORY_KEYS else key
            if key in ("waypoints", "waypoints_deg"):   # one replaces the other
                raw["trajectory"].pop("waypoints", None), raw["trajectory"].pop("waypoints_deg", None)
            raw["trajectory"][key] = value
        elif key in plant.names:
            raw["plant"][key] = value
        elif key in ctrl_names:
            raw["controller_parameters"][key] = value
        else:
            raise ScenarioError(f"unknown parameter {key!r}; valid names: "
                                f"{_valid_names_message(kind, plant, n_wp)}")
    return raw


def _n_waypoints(traj: dict) -> int:
    if "waypoints" in traj:
        return len(numbers(traj["waypoints"], "trajectory.waypoints"))
    if "waypoints_deg" in traj:
        return len(numbers(traj["waypoints_deg"], "trajectory.waypoints_deg"))
    return 3


def steps(stop_time, sampling_period, substep) -> tuple[int, int]:
    if sampling_period <= 0:
        raise ScenarioError(f"sampling_period must be > 0, got {sampling_period!r}")
    if substep < MIN_SUBSTEP:
        raise ScenarioError(f"substep = {substep!r} s is outside its valid range [{MIN_SUBSTEP:g}, inf) s")
    if stop_time <= 0:
        raise ScenarioError(f"stop_time must be > 0, got {stop_time!r}")
    n_sub = round(sampling_period / substep)
    if n_sub < 1 or abs(n_sub * substep - sampling_period) > REL_TOL * sampling_period:
        raise ScenarioError(f"substep {substep!r} s does not divide the sampling period {sampling_period!r} s "
                            f"(ratio {sampling_period / substep!r}, relative tolerance {REL_TOL})")
    if stop_time / sampling_period > MAX_SAMPLES:
        raise ScenarioError(f"stop_time / sampling_period = {stop_time:g} s / {sampling_period:g} s = "
                            f"{stop_time / sampling_period:.3g} samples, more than the {MAX_SAMPLES:,} a run may have")
    n_samples = round(stop_time / sampling_period)
    if n_samples < 1 or abs(n_samples * sampling_period - stop_time) > REL_TOL * stop_time:
        raise ScenarioError(f"stop_time {stop_time!r} s is not a multiple of the sampling period "
                            f"{sampling_period!r} s (ratio {stop_time / sampling_period!r})")
    return n_samples, n_sub


def load_scenario(name: str, scenarios_file=None, **overrides) -> Scenario:
    """The scenario ``name`` of ``scenarios.toml`` (or of the user's ``scenarios_file``, read next to it) with
    ``overrides`` (see the module docstring), resolved by its family (``rnsfmu.family``: ``Family.resolve`` of
    its table merged over the family's defaults table)."""
    data = scenario_tables(scenarios_file)
    if name not in data["scenarios"]:
        raise ScenarioError(f"unknown scenario {name!r}; valid: {', '.join(data['scenarios'])}")
    fam = get_family(scenario_family(name, scenarios_file))
    return fam.resolve(name, merge(data.get(fam.defaults, {}), data["scenarios"][name]), overrides)


def resolve_planar(name: str, raw: dict, overrides: dict) -> Scenario:
    """The planar scenario ``name`` from its table ``raw`` (merged over ``[defaults]``) and ``overrides``."""
    unknown = set(raw) - set(SETTINGS) - {"controller_parameters", "trajectory", "plant", "model"}
    if unknown:
        raise ScenarioError(f"scenario {name!r}: unknown entries {sorted(unknown)}; valid: "
                            f"{', '.join(SETTINGS)}, controller_parameters, trajectory, plant, model")
    return resolve_tables(name, apply_overrides(raw, overrides))


def check_parameters(params, values, name: str, what: str) -> None:
    try:
        check_values(params, values, what)
    except DescriptionError as exc:
        raise ScenarioError(f"scenario {name!r}: {exc}") from None


_FUNCTIONS: dict = {}


def arm_functions(arm) -> dict:
    """``arm.functions()`` built once per arm object and process (building them takes ~0.1 s, a scenario's
    resolution needs them twice; a sweep resolves one scenario per run)."""
    hit = _FUNCTIONS.get(id(arm))
    if hit is None or hit[0] is not arm:
        hit = _FUNCTIONS[id(arm)] = (arm, arm.functions())
    return hit[1]


def _check_pose(plant: PlantSystem, theta0, p_arm, name: str) -> None:
    """Refuse a singular start pose: the task Jacobian (EE position in the arm's plane) loses rank."""
    J = np.array(arm_functions(plant.arm)["J6"](theta0, p_arm))[list(plant.desc.plane), :]
    sv = np.linalg.svd(J, compute_uv=False)
    if sv[-1] < SINGULAR_SV * max(sv[0], 1e-300):
        raise ScenarioError(f"scenario {name!r}: theta0 = {np.degrees(theta0).round(6).tolist()} deg is a singular "
                            f"configuration (smallest singular value of the EE Jacobian {sv[-1]:.3g}, "
                            f"{sv[-1] / max(sv[0], 1e-300):.3g} of the largest; it must be >= {SINGULAR_SV:g}): "
                            f"the laws cannot resolve the task there; bend the arm")


def resolve_tables(name: str, raw: dict) -> Scenario:
    arm_name = raw.get("arm", "paper3r")
    plant = plant_system(arm_name)
    arm = plant.arm
    kind = raw["controller"]
    desc = plant.desc
    n = desc.n
    theta0 = np.radians(numbers(raw.get("theta0_deg", np.degrees(desc.q0)), "theta0_deg", n))

    # --- plant parameters
    pnames = plant.names
    pvals = dict(raw["plant"])
    for key in pvals:
        if key not in pnames:
            raise ScenarioError(f"scenario {name!r}: unknown plant parameter {key!r}; valid: {', '.join(pnames)}")
    pvals = {k: number(v, f"plant parameter {k}") for k, v in pvals.items()}
    q = plant.vector(**{k: v for k, v in pvals.items()})
    check_parameters(plant.params, q, name, "plant")
    fns = arm_functions(arm)
    p_arm = q[:arm.np]
    plane = list(desc.plane)
    _check_pose(plant, theta0, p_arm, name)
    ee0 = np.array(fns["ee"](theta0, p_arm)[0]).ravel()[plane]
    ax = "xyz"
    cx, cz = (f"surface.centre_{ax[i]}" for i in plane)
    radius = q[pnames.index("surface.radius")]
    convex = q[pnames.index("surface.convex")] > 0.5
    if radius <= 0:
        raise ScenarioError(f"surface.radius must be > 0, got {radius!r}")
    centre = ee0 + np.array([0.0, -radius if convex else radius])
    if cx not in pvals:
        q[pnames.index(cx)] = centre[0]
    if cz not in pvals:
        q[pnames.index(cz)] = centre[1]
    centre = np.array([q[pnames.index(cx)], q[pnames.index(cz)]])

    # --- the controller's own model of the arm (default: the plant's, the true one)
    model = np.array(p_arm, dtype=float)
    for key, value in raw.get("model", {}).items():
        if key not in pnames[:arm.np]:
            raise ScenarioError(f"scenario {name!r}: unknown model parameter {key!r}; valid: "
                                f"{', '.join(pnames[:arm.np])}")
        model[pnames.index(key)] = number(value, f"model parameter {key}")
    check_parameters(plant.params[:arm.np], model, name, "model")

    # --- controller parameters
    cparams = controller_parameters(kind)
    cnames = [p.name for p in cparams]
    cvals = {p.name: p.value for p in cparams}
    rel = ee0 - centre
    cvals.update({"surface.centre_x": centre[0], "surface.centre_z": centre[1], "surface.radius": radius,
                  "surface.convex": float(convex), "surface.origin_angle": math.atan2(rel[1], rel[0])})
    for key, value in raw["controller_parameters"].items():
        if key not in cvals:
            raise ScenarioError(f"scenario {name!r}: unknown {kind} controller parameter {key!r}; valid: "
                                f"{', '.join(cnames)}")
        cvals[key] = number(value, f"controller parameter {key}")
    c = np.array([cvals[k] for k in cnames])
    check_parameters(cparams, c, name, f"{kind} controller")

    # --- trajectory
    traj = dict(raw["trajectory"])
    n_wp = _n_waypoints(traj)
    tparams = trajectory_parameters(n_wp)
    tnames = [p.name for p in tparams]
    tvals = {p.name: p.value for p in tparams}
    tvals["traj.radius"] = radius
    if "waypoints" in traj and "waypoints_deg" in traj:
        raise ScenarioError(f"scenario {name!r}: give either trajectory.waypoints (rad) or waypoints_deg, not both")
    if "waypoints" in traj:
        wp = numbers(traj.pop("waypoints"), "trajectory.waypoints", n_wp)
    else:
        wp = np.radians(numbers(traj.pop("waypoints_deg", [0.0, 45.0, 0.0]), "trajectory.waypoints_deg", n_wp))
    tvals.update({f"traj.waypoint{i}": v for i, v in enumerate(wp)})
    if "durations" in traj:
        du = numbers(traj.pop("durations"), "trajectory.durations", n_wp - 1)
        tvals.update({f"traj.duration{i + 1}": v for i, v in enumerate(du)})
    for key, value in traj.items():
        full = key if key.startswith("traj.") else f"traj.{key}"
        if full not in tvals:
            raise ScenarioError(f"scenario {name!r}: unknown trajectory entry {key!r}; valid: "
                                f"{', '.join(TRAJECTORY_KEYS)}, {', '.join(tnames)}")
        tvals[full] = number(value, f"trajectory {key}")
    w = np.array([tvals[k] for k in tnames])
    try:
        check_vector(w, n_wp)
    except ValueError as exc:
        raise ScenarioError(f"scenario {name!r}: {exc}") from None

    # --- initial joint rates
    rule = raw.get("theta_dot0", "zero")
    if isinstance(rule, str) and rule.strip() in THETA_DOT0_RULES:
        if rule.strip() == "zero":
            theta_dot0 = np.zeros(n)
        else:
            a = numbers(raw.get("theta_dot0_a", [10.0] * n), "theta_dot0_a", n)
            J = np.array(fns["J6"](theta0, p_arm))[plane, :]
            theta_dot0 = (np.eye(n) - np.linalg.pinv(J) @ J) @ a
    elif isinstance(rule, str) and not any(ch.isdigit() for ch in rule):
        raise ScenarioError(f"theta_dot0: unknown rule {rule!r}; valid: {', '.join(THETA_DOT0_RULES)} "
                            f"or a list of {n} joint rates [rad/s]")
    else:
        theta_dot0 = numbers(rule, "theta_dot0", n)

    # --- timing
    stop_time = number(raw.get("stop_time", 6.0), "stop_time")
    ts = number(raw.get("sampling_period", 1e-3), "sampling_period")
    h = number(raw.get("substep", 1e-4), "substep")
    n_samples, n_sub = steps(stop_time, ts, h)

    settings = {k: raw[k] for k in SETTINGS if k in raw}
    settings.update({k: copy.deepcopy(raw[k]) for k in ("controller_parameters", "trajectory", "plant")})
    if raw.get("model"):
        settings["model"] = copy.deepcopy(raw["model"])
    return Scenario(
        name=name, description=str(raw.get("description", "")), arm=arm_name, controller=kind,
        delay=boolean(raw.get("delay", False), "delay"), stop_time=stop_time, sampling_period=ts, substep=h,
        n_samples=n_samples, n_substeps=n_sub, theta0=readonly(theta0), theta_dot0=readonly(theta_dot0),
        plant_names=tuple(pnames), q=readonly(q), arm_np=arm.np, controller_names=tuple(cnames), c=readonly(c),
        n_waypoints=n_wp, trajectory_names=tuple(tnames), w=readonly(w), settings=MappingProxyType(settings),
        model=None if np.array_equal(model, p_arm) else readonly(model))


def parse_assignment(text: str) -> tuple[str, object]:
    """``NAME=VALUE`` (CLI ``--set``) -> (name, value): a number, true/false, a comma list, or a word."""
    if "=" not in text:
        raise ScenarioError(f"--set expects NAME=VALUE, got {text!r}")
    name, value = (s.strip() for s in text.split("=", 1))
    if not name:
        raise ScenarioError(f"--set expects NAME=VALUE, got {text!r}")
    low = value.lower()
    if low in ("true", "false"):
        return name, low == "true"
    if "," in value or value.startswith("["):
        return name, [number(v, name) for v in value.strip("[]").split(",") if v.strip()]
    try:
        return name, float(value)
    except ValueError:
        return name, value

