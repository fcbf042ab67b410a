"""The exported C law of a spatial arm, from Python: export it for a scenario, build it, load and evaluate it.

``rnsfmu export-c --arm NAME LAW DIR`` is :func:`export` (and ``make -C DIR`` is :func:`build`); the folder's
layout and the C API are those of :func:`rnsfmu.fmu.export_c.export_spatial_c` (docs/importers/c.md).

* :func:`export_scenario` writes the folder for a resolved spatial scenario: the controller FMU's function with
  the scenario's controller parameters (and the controller's arm model) as defaults, and the inputs the
  controller saw in the scenario's reference run (``recorded_inputs.csv``: the timing program's input);
* :func:`build` runs ``make lib`` (static and shared library) in the folder;
* :class:`CLaw` loads the shared library through ctypes (the JSON manifest says the names, sizes, units and
  parameter ranges; the library's own ``_sizes`` is checked against it), takes the parameters
  (:meth:`CLaw.set_params`, the C ``_init``) and evaluates tau and the diagnostics from the measured state,
  the references, the measured force and the base wrench (:meth:`CLaw.evaluate`, or
  :meth:`CLaw.evaluate_flat` with the FMU's input vector, no allocation per call but the returned copy).

The law itself allocates nothing; a :class:`CLaw` holds its C structs (law, inputs, outputs, work) once.
"""
from __future__ import annotations

import ctypes
import json
import math
import subprocess
from pathlib import Path

import numpy as np

from .engines import run_reference
from .families.spatial.scenarios import resolve_spatial
from .family import is_family
from .fmu.export_c import export_spatial_c, law_prefix
from .fmu.spatial_models import identifiers, spatial_controller_spec
from .plant.arms import arm_description
from .scenarios import ScenarioError, load_scenario, scenario_names
from .scenarios import merge, scenario_tables

INPUT_COLUMNS = {"f_meas": "f_normal"}      # FMU input -> column of a run's table, where the names differ
TAU_COLUMN = "tau_cmd[{k}]"                  # the torque the controller commanded at that row


class CLawError(RuntimeError):
    """The exported law refused or failed (reason in the message)."""


# ------------------------------------------------------------------ export

def default_scenario(arm: str, kind: str, scenarios_file=None):
    """The scenario whose parameters an export of ``kind`` for ``arm`` takes by default: ``ARM-KIND`` (e.g.
    panda-rns) when it exists, else the [spatial_defaults] of scenarios.toml with this arm and law."""
    name = f"{arm}-{kind}"
    if name in scenario_names("spatial", scenarios_file):
        return load_scenario(name, scenarios_file)
    raw = merge(scenario_tables(scenarios_file).get("spatial_defaults", {}), {"arm": arm, "controller": kind,
                                                                     "description": f"[spatial_defaults] for {arm}"})
    return resolve_spatial(name, raw, {})


def recorded_inputs(table, spec) -> tuple[np.ndarray, np.ndarray]:
    """(rows x FMU inputs, rows x n commanded torques) from the table of a spatial run (``rnsfmu run``'s CSV or a
    reference run): the inputs in the order of the controller FMU ``spec``."""
    cols = [INPUT_COLUMNS.get(v.name, v.name) for v in spec.inputs]
    missing = [c for c in cols if c not in table]
    n = sum(1 for v in spec.outputs if v.name.startswith("tau["))
    taus = [TAU_COLUMN.format(k=k) for k in range(1, n + 1)]
    missing += [c for c in taus if c not in table]
    if missing:
        raise ScenarioError(f"the run has no column {', '.join(missing)}: not a spatial run of this arm")
    return (np.column_stack([table[c] for c in cols]), np.column_stack([table[c] for c in taus]))


def export_scenario(scenario, out_dir, record_time: float | None = None, progress: bool = False, say=None) -> Path:
    """Write the C export of the controller of the spatial scenario ``scenario`` into ``out_dir``: its
    parameters as defaults, the inputs of its reference run over ``record_time`` seconds (default: the whole
    run) as the recorded inputs; ``say(text)`` is told before the run."""
    if not is_family(scenario, "spatial"):
        raise ScenarioError(f"scenario {scenario.name!r} is {scenario.family}: the spatial export needs a spatial "
                            f"scenario (`rnsfmu export-c rns|os DIR` exports the planar law)")
    if record_time is not None and not (math.isfinite(record_time) and 0 < record_time <= scenario.stop_time):
        raise ScenarioError(f"--record-time must be in (0, {scenario.stop_time:g}] s (the scenario's stop_time), "
                            f"got {record_time!r}")
    desc = arm_description(scenario.arm)
    kind = scenario.controller
    spec = spatial_controller_spec(desc, kind, identifiers(scenario.arm)[kind])
    fmu_values = scenario.fmu_values()["controller"]
    missing = [v.name for v in spec.parameters if v.name not in fmu_values]
    if missing:
        raise ScenarioError(f"scenario {scenario.name!r} gives no value for the controller parameters {missing}")
    values = np.array([fmu_values[v.name] for v in spec.parameters])
    run = scenario if record_time is None else load_scenario_like(scenario, stop_time=record_time)
    if say:
        say(f"recording the inputs of {scenario.name} (reference engine, {run.stop_time:g} s)")
    table = run_reference(run, progress=progress)
    u, tau = recorded_inputs(table, spec)
    source = (f"scenario {scenario.name} ({scenario.description or 'no description'}); recorded inputs: its "
              f"reference run, {len(u)} samples of {scenario.sampling_period:g} s")
    return export_spatial_c(spec, out_dir, scenario.arm, kind, values, u, tau, source=source,
                            period=scenario.sampling_period)


def load_scenario_like(scenario, **overrides):
    """``scenario`` again with some settings overridden (it must come from a name that resolves again)."""
    raw = {k: v for k, v in scenario.settings.items()}
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}
    return resolve_spatial(scenario.name, raw, overrides)


def build(folder, target: str = "lib") -> Path:
    """``make -C folder target`` (``lib``: the static and the shared library); the shared library's path."""
    folder = Path(folder)
    manifest = _manifest(folder)
    try:
        r = subprocess.run(["make", "-C", str(folder), target], capture_output=True, text=True)
    except FileNotFoundError:
        raise CLawError("make not found: building the exported law needs make and a C compiler") from None
    if r.returncode != 0:
        tail = (r.stdout + r.stderr).strip().splitlines()[-5:]
        raise CLawError(f"make -C {folder} {target} failed: " + " | ".join(tail))
    return folder / manifest["library"]


# ------------------------------------------------------------------ the binding

def _manifest(folder: Path) -> dict:
    found = sorted(folder.glob("rnsfmu_*.json"))
    if len(found) != 1:
        raise CLawError(f"{folder}: not an export of `rnsfmu export-c --arm ...` (expected one rnsfmu_*.json "
                        f"manifest, found {len(found)})")
    data = json.loads(found[0].read_text())
    if data.get("format") != "rnsfmu-claw-1":
        raise CLawError(f"{found[0]}: unknown manifest format {data.get('format')!r}")
    return data


class CLaw:
    """The exported law of ``folder`` (built: ``lib<prefix>.so`` present; :func:`build` makes it), initialised
    with ``params`` (see :meth:`set_params`; default: the export's defaults) and the sample period ``period`` [s]
    (default: the export's, its scenario's sampling period)."""

    def __init__(self, folder, params=None, period: float | None = None, **named):
        self.folder = Path(folder)
        m = self.manifest = _manifest(self.folder)
        self.prefix = m["prefix"]
        lib_path = self.folder / m["library"]
        if not lib_path.is_file():
            raise CLawError(f"{lib_path} not built: run make -C {self.folder} lib (or rnsfmu.claw.build)")
        self.lib = ctypes.CDLL(str(lib_path.resolve()))
        self.param_names = [p["name"] for p in m["parameters"]]
        self.defaults = np.array([p["value"] for p in m["parameters"]], dtype=float)
        self.inputs = [(g["name"], g["size"]) for g in m["inputs"]]
        self.outputs = [(g["name"], g["size"]) for g in m["outputs"]]
        self.n = int(m["n_joints"])
        self.n_params, self.n_in = len(self.param_names), sum(s for _, s in self.inputs)
        self.n_out = sum(s for _, s in self.outputs)
        w = m["work"]
        nx = self.n_states = int(m["n_states"])
        fields = [("arg", ctypes.c_void_p * w["arg"]), ("res", ctypes.c_void_p * w["res"]),
                  ("iw", ctypes.c_longlong * w["iw"]), ("w", ctypes.c_double * w["w"]),
                  ("x_next", ctypes.c_double * max(nx, 1))]
        work_t = type(f"{self.prefix}_work_t", (ctypes.Structure,), {"_fields_": fields})
        law_t = type(f"{self.prefix}_t", (ctypes.Structure,), {"_fields_": [
            ("params", ctypes.c_double * self.n_params), ("period", ctypes.c_double),
            ("x", ctypes.c_double * max(nx, 1))]})
        self._law = law_t()
        self._in = (ctypes.c_double * self.n_in)()
        self._out = (ctypes.c_double * self.n_out)()
        self._work = work_t()
        f = self._fn
        f("sizes", None, [ctypes.POINTER(ctypes.c_longlong)])
        sizes = (ctypes.c_longlong * 8)()
        self.lib[f"{self.prefix}_sizes"](sizes)
        want = [self.n_params, self.n_in, self.n_out, nx, 8 * self.n_in, 8 * self.n_out, ctypes.sizeof(law_t),
                ctypes.sizeof(work_t)]
        if list(sizes) != want:
            raise CLawError(f"{lib_path.name} does not match its manifest (sizes {list(sizes)}, manifest {want}): "
                            f"rebuild it (make -C {self.folder} clean lib)")
        self._init = f("init", ctypes.c_int, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double])
        self._eval = f("evaluate", ctypes.c_int, [ctypes.c_void_p] * 4)
        self._errors = {code: name for name, code in m["errors"].items()}
        self._in_view = np.frombuffer(self._in, dtype=np.float64)
        self._out_view = np.frombuffer(self._out, dtype=np.float64)
        self.params = self.defaults.copy()
        self.period = float(m["default_period"])
        self.set_params(params, period=period, **named)

    def _fn(self, name, restype, argtypes):
        fn = self.lib[f"{self.prefix}_{name}"]
        fn.restype, fn.argtypes = restype, argtypes
        return fn

    def set_params(self, params=None, period: float | None = None, **named) -> np.ndarray:
        """Initialise the law (the C ``_init``: parameters, sample period [s], the state to its start) with
        ``params``: None (the export's defaults), a full vector in the manifest's order, or a dict by name;
        ``named`` (``k_rl=1.0``; names like ``q_posture[1]`` through the dict) override single entries; ``period``
        None keeps the present one. CLawError names the first invalid parameter (the law keeps its previous
        parameters and state). Returns the vector now in use."""
        if params is None:
            vec = self.defaults.copy()
        elif isinstance(params, dict):
            vec = self.defaults.copy()
            named = {**params, **named}
        else:
            vec = np.asarray(params, dtype=float).ravel()
            if vec.size != self.n_params:
                raise CLawError(f"{vec.size} parameter values, {self.prefix} has {self.n_params}")
            vec = vec.copy()
        for k, v in named.items():
            if k not in self.param_names:
                raise CLawError(f"{self.prefix} has no parameter {k!r}")
            vec[self.param_names.index(k)] = float(v)
        h = self.period if period is None else float(period)
        buf = (ctypes.c_double * self.n_params)(*vec)
        rc = self._init(ctypes.byref(self._law), buf, h)
        if rc > 0:
            p = self.manifest["parameters"][rc - 1]
            lo = "-inf" if p["min"] is None else f"{p['min']:g}"
            hi = "inf" if p["max"] is None else f"{p['max']:g}"
            raise CLawError(f"{self.prefix}: parameter {p['name']} = {float(vec[rc - 1])!r} is invalid "
                            f"({p['type']}, range [{lo}, {hi}], finite)")
        if rc != 0:
            why = {-2: f"the period {h!r} s is not a positive number", -3: "the initial state is not finite"}
            raise CLawError(f"{self.prefix}_init failed: {why.get(rc, rc)}")
        self.params, self.period = vec, h
        return vec.copy()

    def reset(self) -> None:
        """The state back to its initial value (parameters and period kept)."""
        self.set_params(self.params)

    @property
    def state(self) -> np.ndarray:
        """The law's state (the task integrators; empty without states)."""
        return np.array(self._law.x[:self.n_states], dtype=float)

    def evaluate_flat(self, u) -> np.ndarray:
        """All outputs (the FMU's order) for the FMU's input vector ``u`` (theta, theta_dot, f_meas, p_des, v_des,
        a_des, f_des, base_force, base_moment), then the state advanced by one period (one sample: call it once per
        sample); CLawError with the C error code's name when it fails (the state unchanged)."""
        u = np.asarray(u, dtype=np.float64).ravel()
        if u.size != self.n_in:
            raise CLawError(f"{u.size} inputs, {self.prefix} takes {self.n_in}")
        self._in_view[:] = u
        rc = self._eval(ctypes.byref(self._law), ctypes.byref(self._in), ctypes.byref(self._out),
                        ctypes.byref(self._work))
        if rc != 0:
            raise CLawError(f"{self.prefix}_evaluate failed: {self._errors.get(rc, rc)} "
                            f"({'a non-finite input' if self._errors.get(rc) == 'ERR_INPUT' else 'see the header'})")
        return self._out_view.copy()

    def flat_inputs(self, **inputs) -> np.ndarray:
        """The FMU input vector from the inputs by group name (``theta=..., f_meas=...``; each of its size)."""
        unknown = set(inputs) - {name for name, _ in self.inputs}
        missing = [name for name, _ in self.inputs if name not in inputs]
        if unknown or missing:
            raise CLawError(f"{self.prefix}: " + (f"unknown inputs {sorted(unknown)}; " if unknown else "")
                            + (f"missing inputs {missing}; " if missing else "")
                            + f"the inputs: {', '.join(f'{n}[{s}]' for n, s in self.inputs)}")
        parts = []
        for name, size in self.inputs:
            v = np.asarray(inputs[name], dtype=float).ravel()
            if v.size != size:
                raise CLawError(f"{self.prefix}: input {name} has {size} entries, got {v.size}")
            parts.append(v)
        return np.concatenate(parts)

    def evaluate(self, **inputs) -> dict[str, np.ndarray]:
        """The outputs by name (``tau`` (n), ``F_B_force`` ...) for the inputs by name (:meth:`flat_inputs`)."""
        y = self.evaluate_flat(self.flat_inputs(**inputs))
        out, k = {}, 0
        for name, size in self.outputs:
            out[name] = y[k:k + size]
            k += size
        return out

    def tau(self, **inputs) -> np.ndarray:
        return self.evaluate(**inputs)["tau"]


def select_scenario(arm: str | None, kind: str, scenario: str | None = None, scenarios_file=None):
    """The scenario an export of law ``kind`` takes its parameters and recorded inputs from: ``scenario`` (a
    spatial one running ``kind``, on ``arm`` when given), else :func:`default_scenario` of ``arm``."""
    if scenario is None:
        if arm is None:
            raise ScenarioError("a spatial export needs an arm or a scenario")
        return default_scenario(arm, kind, scenarios_file)
    sc = load_scenario(scenario, scenarios_file)
    if not is_family(sc, "spatial"):
        raise ScenarioError(f"scenario {scenario!r} is {sc.family}: a spatial export takes a spatial scenario "
                            f"(`rnsfmu export-c {kind} DIR` exports the planar law)")
    if sc.controller != kind or (arm is not None and sc.arm != arm):
        raise ScenarioError(f"scenario {scenario!r} runs {sc.controller} on arm {sc.arm!r}, not {kind}"
                            + (f" on {arm!r}" if arm is not None else ""))
    return sc


__all__ = ["CLaw", "CLawError", "build", "default_scenario", "export_scenario", "law_prefix", "recorded_inputs",
           "select_scenario"]
