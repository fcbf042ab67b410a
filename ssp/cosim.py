"""Run an ``.ssp`` on libcosim (the OSP co-simulation library) through libcosimpy.

What libcosim does with our archives (libcosimpy 0.0.6; read from libcosim's ssp_parser /
ssp_loader / fixed_step_algorithm / slave_simulator and checked by the tests):

* ``CosimExecution.from_ssp_file(path)`` extracts the .ssp and parses ``SystemStructure.ssd``
  with *literal* prefixes (``ssd:``, ``ssc:``, ``ssv:``, ``osp:``); the step size comes from
  ``DefaultExperiment/Annotations/Annotation[@type='com.opensimulationplatform']/
  osp:Algorithm/osp:FixedStepAlgorithm/@baseStepSize`` (seconds) or from ``step_size`` given
  in integer nanoseconds; ``DefaultExperiment/@stopTime`` is not used (``simulate_until``);
* parameter bindings: each component's first ``ParameterBinding`` (.ssv) is applied as
  initial values; a name that the FMU does not have is only logged as a warning (so this
  module checks the archive with :func:`rnsfmu.ssp.runner.load` first); values for inputs are
  accepted but only set at the first initialisation iteration;
* connector units and types are not compared, unconnected inputs are not reported (the
  checks of ``load`` again);
* initialisation: start values, ``fmi2SetupExperiment`` + ``fmi2EnterInitializationMode``,
  every exposed output read, then as many iterations (set inputs, read outputs, transfer) as
  there are components, then ``fmi2ExitInitializationMode``: the initial outputs ARE
  propagated, so the first step applies the torque computed from the plant's initial outputs;
* stepping: every component steps in parallel from the values transferred after the previous
  step (Jacobi): the controller's output read after its step is the law of the inputs of the
  step before, so the torque over [t_k, t_k+1] is tau_cmd(t_k-1) (tau_cmd(t_0) over the first);
* an FMU error during initialisation is thrown in a worker thread and aborts the process
  (``std::terminate``): the execution therefore runs in a child process.

The time-series observer records every variable at each step, step 0 being the state after
initialisation. Row k of the result holds what the fmpy runner records at t_k: the outputs of
the components without direct feedthrough observed at step k, the outputs of the feedthrough
ones (the controller) and every input observed at step k + 1 (computed from / holding the
values transferred at t_k); so one step more than the stop time is simulated.
"""
from __future__ import annotations

import ctypes
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from .runner import RawResult, SSPRunError, check_timing, feedthrough, load, models
from .sspxml import SSPError

NS_PER_S = 1_000_000_000


def to_ns(seconds: float, what: str) -> int:
    """Seconds -> integer nanoseconds (libcosim's time unit); SSPError unless exact to 1e-9 relative."""
    ns = round(seconds * NS_PER_S)
    if ns <= 0 or abs(ns - seconds * NS_PER_S) > 1e-9 * seconds * NS_PER_S + 1e-6:
        raise SSPError(f"{what} {seconds!r} s is not a positive whole number of nanoseconds (libcosim's time unit)")
    return ns


LIBCOSIM_MISSING = ("libcosim runs need the libcosimpy package, which is not installed: "
                    "pip install 'rnsfmu[libcosim]'")


def have_libcosim() -> bool:
    """Whether libcosimpy (libcosim's Python binding, the extra ``rnsfmu[libcosim]``) is installed."""
    import importlib.util
    return importlib.util.find_spec("libcosimpy") is not None


def simulate_libcosim(path, step=None, stop=None, progress=False, timeout: float = 600.0) -> RawResult:
    """Run the archive on libcosim (Jacobi); the same RawResult as :func:`rnsfmu.ssp.runner.simulate`."""
    del progress  # libcosim runs in one call
    if not have_libcosim():
        raise SSPError(LIBCOSIM_MISSING)
    path = Path(path).resolve()
    if not path.is_file():
        raise SSPError(f"{path}: no such file")
    with tempfile.TemporaryDirectory(prefix="rnsfmu-cosim-") as tmp:
        # libcosim extracts what it is given without checking member names: it gets our own copy, and
        # only after load() has vetted that very copy (every member, every FMU inside) and checked the rest
        original, path = path, Path(tmp) / path.name
        shutil.copyfile(original, path)
        (Path(tmp) / "checked").mkdir()
        info = load(path, Path(tmp) / "checked")
        h, t_end, N = check_timing(info, step, stop)
        h_ns = to_ns(h, "step size")
        if abs(info.start_time) > 0:
            raise SSPError(f"{original.name}: libcosim runs start at t = 0 here (startTime {info.start_time!r})")
        variables = [(c.name, v.name, v.valueReference)
                     for c in info.components for v in c.model_description.modelVariables
                     if v.causality in ("output", "input")]
        spec = {"ssp": str(path), "step_ns": None if step is None else h_ns, "h_ns": h_ns, "steps": N + 1,
                "variables": variables, "out": str(Path(tmp) / "result.npz")}
        spec_file = Path(tmp) / "spec.json"
        spec_file.write_text(json.dumps(spec))
        env = {k: v for k, v in os.environ.items() if k != "PYTHONFAULTHANDLER"}
        env["TMPDIR"] = tmp      # libcosim unpacks the archive under TMPDIR and leaves it: clean it with ours
        try:
            r = subprocess.run([sys.executable, "-m", "rnsfmu.ssp.cosim", str(spec_file)], capture_output=True,
                               text=True, timeout=timeout, env=env)
        except subprocess.TimeoutExpired:
            raise SSPRunError(f"libcosim run of {original.name} did not finish within {timeout:g} s; stopped",
                              None) from None
        if r.returncode != 0 or not Path(spec["out"]).is_file():
            msg = [ln for ln in (r.stdout + r.stderr).strip().splitlines() if ln.strip()]
            text = "\n".join(msg)
            comp = next((c.name for c in info.components if f"{c.name}:" in text), None)
            if comp is None:   # an FMU's own message names the variable, not the instance
                m = re.search(r"non-finite output (\S+)", text)
                owners = [c.name for c in info.components if m and any(
                    v.name == m.group(1) and v.causality == "output" for v in c.model_description.modelVariables)]
                comp = owners[0] if len(owners) == 1 else None
            how = (f"aborted by signal {-r.returncode} (an FMU error during libcosim's initialisation terminates "
                   f"the process)" if r.returncode < 0 else f"failed (exit code {r.returncode})")
            raise SSPRunError(f"libcosim run of {original.name} {how}; component {comp!r}:\n  " + "\n  ".join(msg[-8:]),
                              comp)
        res = np.load(spec["out"])
        samples, wall = res["samples"], float(res["wall"])       # (steps + 1, variables)
    ft = {c.name: feedthrough(c.model_description) for c in info.components}
    kinds = {(c.name, v.name): v.causality for c in info.components for v in c.model_description.modelVariables}
    columns, data = [], np.empty((N + 1, len(variables)))
    for j, (comp, name, _) in enumerate(variables):
        later = kinds[(comp, name)] == "input" or ft[comp]
        data[:, j] = samples[1:N + 2, j] if later else samples[0:N + 1, j]
        columns.append(f"{comp}.{name}")
    params = {}
    for c in info.components:
        vals = {v.name: float(v.start) if v.type == "Real" and v.start is not None else math.nan
                for v in c.model_description.modelVariables if v.causality == "parameter"}
        vals.update({b.name: float(b.value) for b in c.parameters})
        params[c.name] = vals
    return RawResult(info.start_time + h * np.arange(N + 1), columns, data, params, "libcosim", wall * N / (N + 1),
                     models(info))


# --------------------------------------------------------------------------- child process

def _child(spec_file: str) -> int:
    import time
    from libcosimpy._internal import libcosimc, wrap_function
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    spec = json.loads(Path(spec_file).read_text())
    log_output_level(CosimLogLevel.ERROR)
    steps = spec["steps"]
    try:
        ex = CosimExecution.from_ssp_file(spec["ssp"], step_size=spec["step_ns"])
    except AssertionError as e:
        from libcosimpy._internal import get_last_error_message
        print(f"cannot create the execution: {e}: {get_last_error_message()}", file=sys.stderr)
        return 2
    index = {i.name.decode(): i.index for i in ex.slave_infos()}
    refs = {}
    for comp, i in index.items():
        for v in ex.slave_variables(i):
            refs[(comp, v.name.decode())] = v.reference
    ts = CosimObserver.create_time_series(buffer_size=steps + 2)
    ex.add_observer(ts)
    cols = []
    for comp, name, _ in spec["variables"]:
        key = (comp, name)
        if comp not in index or key not in refs:
            print(f"libcosim has no variable {comp}.{name}", file=sys.stderr)
            return 2
        ts.start_time_series(index[comp], refs[key], CosimVariableType.REAL)
        cols.append((index[comp], refs[key]))
    t0 = time.perf_counter()
    ok = ex.step(steps)
    wall = time.perf_counter() - t0
    status = ex.status()
    if not ok or status.current_time != steps * spec["h_ns"]:
        from libcosimpy._internal import get_last_error_message
        print(f"libcosim stopped at t = {status.current_time / NS_PER_S:.9g} s (step "
              f"{status.current_time // spec['h_ns']} of {steps}): {get_last_error_message()}", file=sys.stderr)
        return 3
    # libcosimpy trims samples whose step number is 0 (step 0 included): call the C function directly
    get = wrap_function(libcosimc(), "cosim_observer_slave_get_real_samples", ctypes.c_int64,
                        [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint32, ctypes.c_int64, ctypes.c_size_t,
                         ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p])
    n = steps + 1
    samples = np.empty((n, len(cols)))
    vals, stepno, times = np.empty(n), np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    obs = ctypes.cast(ts.ptr(), ctypes.c_void_p)
    for j, (si, vr) in enumerate(cols):
        got = get(obs, si, vr, 0, n, vals.ctypes.data, stepno.ctypes.data, times.ctypes.data)
        if got != n or not np.array_equal(stepno, np.arange(n)):
            print(f"time series of slave {si} variable {vr}: {got} samples, steps {stepno[:3]}...", file=sys.stderr)
            return 4
        samples[:, j] = vals
    np.savez(spec["out"], samples=samples, wall=wall)
    return 0


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1]))
