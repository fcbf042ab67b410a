"""The runner's stepping loop in C: the same calls as the Python loop of ``runner.simulate``, in the same order, with
the same values, without Python's cost per call (about 0.8 us a ctypes call on the 2-core machine: 6-9 us per
communication step of a three-FMU system, against 0.1-0.3 us here).

The C (``SOURCE``) is ours alone (nothing of an archive reaches it), compiled once per source, compiler (its file:
path, size, time) and flags with the system's C compiler (``$CC``, else ``cc``; ``-O2 -ffp-contract=off``: the time ``t0 + k h`` and every
copied value bit for bit as the Python loop computes them) into a cache folder (``cache_dir()``), written under a
temporary name and moved into place, so runs in parallel share it. Without a compiler (or when the compile fails,
or ``RNSFMU_SSP_LOOP=python``) ``library()`` returns None and says why (``unavailable()``): the runner steps in
Python, with the same results (tests/test_runner_identity.py runs both).

One call ``run(...)`` steps k = k0 .. k1 - 1: per step the program (gather the inputs from the outputs, apply the
connections' linear transformations, then
fmi2SetReal / fmi2GetReal), the row recorded (every output, then every input), and unless k = N every component's
fmi2DoStep(t0 + k h, h); it stops at the first status above fmi2Warning and says where (``at``: the step, ``where``:
the program's call, or -1 - i for component i's doStep)."""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SOURCE = r"""
#include <stddef.h>
#include <stdint.h>
#include <string.h>

typedef int (*values_fn)(void*, const unsigned int*, size_t, double*);
typedef int (*step_fn)(void*, double, double, int);

typedef struct {            /* one call of the program: gather (n_gather > 0), then fn(c, vr, n, values) */
    values_fn fn;
    void* c;
    const unsigned int* vr;
    size_t n;
    double* values;
    const intptr_t* gather; /* into[i] = y[gather[i]], i < n_gather */
    size_t n_gather;
    double* into;
    const intptr_t* lin_at; /* then into[lin_at[j]] = lin_factor[j] * into[lin_at[j]] + lin_offset[j], j < n_lin */
    const double* lin_factor;
    const double* lin_offset;
    size_t n_lin;
} rnsfmu_op;

typedef struct {
    step_fn fn;
    void* c;
} rnsfmu_step;

int rnsfmu_ssp_run(const rnsfmu_op* program, int n_program, const rnsfmu_step* steps, int n_steps,
                   const double* y, const double* row, size_t width, double* rows,
                   long long k0, long long k1, long long n_last, double t0, double h,
                   long long* at, int* where)
{
    long long k;
    for (k = k0; k < k1; ++k) {
        const double t = t0 + (double)k * h;
        int i, st;
        for (i = 0; i < n_program; ++i) {
            const rnsfmu_op* op = program + i;
            size_t g;
            for (g = 0; g < op->n_gather; ++g)
                op->into[g] = y[op->gather[g]];
            for (g = 0; g < op->n_lin; ++g)          /* the connections' ssc:LinearTransformation */
                op->into[op->lin_at[g]] = op->lin_factor[g] * op->into[op->lin_at[g]] + op->lin_offset[g];
            st = op->fn(op->c, op->vr, op->n, op->values);
            if (st > 1) { *at = k; *where = i; return st; }
        }
        memcpy(rows + (size_t)(k - k0) * width, row, width * sizeof(double));
        if (k == n_last)
            break;
        for (i = 0; i < n_steps; ++i) {
            st = steps[i].fn(steps[i].c, t, h, 1);
            if (st > 1) { *at = k; *where = -1 - i; return st; }
        }
    }
    *at = k1;
    *where = 0;
    return 0;
}
"""
FLAGS = ["-O2", "-ffp-contract=off", "-std=c99", "-shared", "-fPIC"]
LOOP_ENV = "RNSFMU_SSP_LOOP"         # "python": never the C loop
EXT = {"win32": ".dll", "darwin": ".dylib"}.get(sys.platform, ".so")


class Op(ctypes.Structure):
    _fields_ = [("fn", ctypes.c_void_p), ("c", ctypes.c_void_p), ("vr", ctypes.c_void_p), ("n", ctypes.c_size_t),
                ("values", ctypes.c_void_p), ("gather", ctypes.c_void_p), ("n_gather", ctypes.c_size_t),
                ("into", ctypes.c_void_p), ("lin_at", ctypes.c_void_p), ("lin_factor", ctypes.c_void_p),
                ("lin_offset", ctypes.c_void_p), ("n_lin", ctypes.c_size_t)]


class Step(ctypes.Structure):
    _fields_ = [("fn", ctypes.c_void_p), ("c", ctypes.c_void_p)]


_state: dict = {}      # "lib": the loaded library or None, "why": the reason it is None


def cache_dir() -> Path:
    """``$RNSFMU_BUILD_DIR/ssp-loop`` when set (the project's build folder), else ``ssp-loop`` in the user's cache
    folder (``$XDG_CACHE_HOME/rnsfmu`` or ``~/.cache/rnsfmu``; macOS ``~/Library/Caches/rnsfmu``, Windows
    ``%LOCALAPPDATA%\\rnsfmu\\Cache``)."""
    env = os.environ.get("RNSFMU_BUILD_DIR", "")
    if env:
        return Path(env).expanduser() / "ssp-loop"
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local") / "rnsfmu" / "Cache"
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Caches" / "rnsfmu"
    else:
        xdg = os.environ.get("XDG_CACHE_HOME", "")
        base = (Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache") / "rnsfmu"
    return base / "ssp-loop"


def _compiler():
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    return shutil.which(cc) if cc else None


def _build(folder: Path):
    """The compiled loop in ``folder`` (built when missing); (path, None) or (None, why)."""
    cc = _compiler()
    if not cc:
        return None, "no C compiler ($CC, cc or gcc)"
    try:      # the compiler by what it is on disk (no `cc --version` process at every run's start)
        real = os.path.realpath(cc)
        st = os.stat(real)
    except OSError as e:
        return None, f"{cc}: {e}"
    key = hashlib.sha256("\0".join([SOURCE, *FLAGS, real, str(st.st_size), str(st.st_mtime_ns)]).encode()
                         ).hexdigest()[:16]
    lib = folder / f"rnsfmu_ssp_loop-{key}{EXT}"
    if lib.is_file():
        return lib, None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:
            src, out = Path(tmp) / "loop.c", Path(tmp) / f"loop{EXT}"
            src.write_text(SOURCE)
            r = subprocess.run([cc, *FLAGS, "-o", str(out), str(src)], capture_output=True, text=True, timeout=120)
            if r.returncode != 0:
                last = (r.stderr.strip().splitlines() or ["failed"])[-1]
                return None, f"compiling the loop with {cc} failed: {last[:300]}"
            os.replace(out, lib)
    except (OSError, subprocess.SubprocessError) as e:
        return None, f"building the loop in {folder} failed: {e}"
    return lib, None


def library():
    """The loaded loop (its ``rnsfmu_ssp_run`` prototyped), or None (``unavailable()`` says why); built at the
    first call of a process, loaded once."""
    if "lib" not in _state:
        lib, why = None, None
        if os.environ.get(LOOP_ENV, "") == "python":
            why = f"{LOOP_ENV}=python"
        else:
            path, why = _build(cache_dir())
            if path is not None:
                try:
                    lib = ctypes.CDLL(str(path))
                    f = lib.rnsfmu_ssp_run
                    f.restype = ctypes.c_int
                    f.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p,
                                  ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_longlong,
                                  ctypes.c_longlong, ctypes.c_longlong, ctypes.c_double, ctypes.c_double,
                                  ctypes.POINTER(ctypes.c_longlong), ctypes.POINTER(ctypes.c_int)]
                except (OSError, AttributeError) as e:
                    lib, why = None, f"loading {path} failed: {e}"
        _state["lib"], _state["why"] = lib, why
    return _state["lib"]


def unavailable() -> str | None:
    """Why ``library()`` is None (None when it is not)."""
    library()
    return _state["why"]
