"""Random FMI 2.0 and FMI 3.0 call-sequence fuzzing of the project's four FMUs, plain and under sanitizers: both
faces of the FMI core (fmu_src/cosimulation.c under fmi2Functions.c and fmi3Functions.c).

The harnesses are ``tests/fuzz/fmi2_fuzz.c`` and ``tests/fuzz/fmi3_fuzz.c`` (see their headers): each dlopens
an FMU's library and runs S random call sequences, sequence i with the seed BASE + i, each
in a forked child with an alarm; a crash or hang is reported with its seed::

    build/.../fmi2_fuzz SPEC --seed N --count 1 --trace

The FMI 3.0 tests (``*_fmi3``) take the FMI 3.0 FMUs of tests/test_fmi3.py (build/fmus3) and are marked slow
(they compile them when not built yet); the FMI 3.0 harness has no memory callbacks to count (FMI 3.0 has
none): its leaks are LeakSanitizer's.

(the test prints the SPEC path and the command). Normal mode runs a few hundred
sequences per FMU; ``pytest --long`` thousands. Numbers are printed with ``pytest -n 0 -s``.

Sanitizer variant: every FMU's ``sources/*.c`` compiled with AddressSanitizer and
UndefinedBehaviorSanitizer into a separate .so (cached by a content hash of the
sources and flags), the harness linked with the same flags; (a) a plausible run of
1000 steps of the default experiment and (b) the fuzzer, with no sanitizer report
allowed. The CasADi-generated file gets the same sanitizers except the per-access
UBSan checks alignment, null, pointer-overflow and object-size (ASan covers those
accesses) and line tables (-g1) instead of full debug info: with them GCC needs
minutes per file (plant 131 s, RNS-C 438 s), without them seconds. The wrapper gets
everything.

FMU states still held when an instance is freed are counted as "state_leaks" and
only printed unless RNSFMU_FUZZ_STRICT_STATE_LEAKS=1 (fmi2FreeInstance freeing
them is work in progress in the wrapper).
"""
from __future__ import annotations

import concurrent.futures
import fcntl
import hashlib
import os
import re
import shutil
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import read_model_description  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which(os.environ.get("CC", "gcc")) is None, reason="needs gcc")

HERE = Path(__file__).resolve().parent
HARNESS = HERE / "fuzz" / "fmi2_fuzz.c"
HARNESS3 = HERE / "fuzz" / "fmi3_fuzz.c"        # the FMI 3.0 face's
FMI3_HEADERS = HERE.parent / "fmu_src" / "fmi3"  # the standard FMI 3.0 headers rnsfmu ships
FMU3_DIR = HERE.parent / "build" / "fmus3"        # the FMI 3.0 FMUs of tests/test_fmi3.py (built once, shared)
CC = os.environ.get("CC", "gcc")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wshadow", "-Wstrict-prototypes",
          "-Wmissing-prototypes", "-Wformat", "-Wformat-security"]
SAN = ["-fsanitize=address,undefined,float-cast-overflow", "-fno-sanitize-recover=all",
       "-fno-omit-frame-pointer"]
SAN_WRAPPER = SAN + ["-O1", "-g"]
SAN_GENERATED = SAN + ["-fno-sanitize=alignment,null,pointer-overflow,object-size", "-O1", "-g1"]
SAN_ENV = {"ASAN_OPTIONS": "detect_leaks={leaks}:halt_on_error=1:abort_on_error=0:allocator_may_return_null=1",
           "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"}
SAN_MARKERS = ("ERROR: AddressSanitizer", "ERROR: LeakSanitizer", "runtime error:", "SUMMARY: UndefinedBehavior",
               "SUMMARY: AddressSanitizer")

BASE_SEED = 1
# sequences per FMU: (normal, --long)
PLAIN_COUNT = (2000, 100000)
SAN_COUNT = (500, 20000)
SAN_STEPS = 1000


# ------------------------------------------------------------------ helpers

@contextmanager
def locked(path: Path):
    """An exclusive lock file: other pytest sessions in the same checkout share the cache."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def run(cmd, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)


def compile_or_fail(cmd, what):
    r = run(cmd)
    if r.returncode != 0:
        raise AssertionError(f"{what} failed: {' '.join(map(str, cmd))}\n{r.stdout}{r.stderr}")


def digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        b = p if isinstance(p, bytes) else str(p).encode()
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)
    return h.hexdigest()[:20]


def cc_version() -> str:
    return run([CC, "--version"]).stdout


def header_dir() -> Path:
    from rnsfmu.fmu.builder import fmi_header_dir
    return fmi_header_dir()


def write_spec(path: Path, fmu_dir: Path, library: Path) -> Path:
    """The harness's view of a modelDescription.xml."""
    md = read_model_description(str(fmu_dir / "modelDescription.xml"))
    de = md.defaultExperiment
    lines = [f"library {library}", f"guid {md.guid}", f"resources {(fmu_dir / 'resources').as_uri()}",
             "experiment {!r} {!r} {!r}".format(float(de.startTime or 0.0) if de else 0.0,
                                                float(de.stopTime or 1.0) if de else 1.0,
                                                float(de.stepSize or 1e-3) if de else 1e-3)]
    lines += [f"category {c.name}" for c in md.logCategories]
    code = {"Real": "R", "Integer": "I", "Boolean": "B", "String": "S", "Enumeration": "E"}

    def num(x):
        if x is None:
            return "-"
        if str(x) in ("true", "false"):
            return "1.0" if str(x) == "true" else "0.0"
        try:
            return repr(float(x))
        except ValueError:
            return "-"

    for v in md.modelVariables:
        lines.append(f"var {v.valueReference} {code[v.type]} {v.causality} {v.variability} "
                     f"{num(v.start)} {num(v.min)} {num(v.max)}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _count3(v, by_vr) -> int:
    """The number of elements of an FMI 3.0 variable (the product of its dimensions)."""
    n = 1
    for d in v.dimensions:
        n *= int(d.start) if d.start is not None else int(by_vr[d.valueReference].start)
    return n


def write_spec3(path: Path, fmu_dir: Path, library: Path) -> Path:
    """The FMI 3.0 harness's view of a modelDescription.xml (tests/fuzz/fmi3_fuzz.c)."""
    md = read_model_description(str(fmu_dir / "modelDescription.xml"))
    de = md.defaultExperiment
    by_vr = {v.valueReference: v for v in md.modelVariables}
    n_states = sum(_count3(u.variable, by_vr) for u in md.derivatives)
    lines = [f"library {library}", f"token {md.instantiationToken or md.guid}",
             "experiment {!r} {!r} {!r}".format(float(de.startTime or 0.0) if de else 0.0,
                                                float(de.stopTime or 1.0) if de else 1.0,
                                                float(de.stepSize or 1e-3) if de else 1e-3),
             f"me {int(md.modelExchange is not None)}", f"states {n_states}"]
    lines += [f"category {c.name}" for c in md.logCategories]
    code = {"Float64": "F", "Int32": "I", "Int64": "E", "Enumeration": "E", "Boolean": "B"}

    def num(x):
        if x is None:
            return "-"
        first = str(x).split()[0] if str(x).split() else ""
        if first in ("true", "false"):
            return "1.0" if first == "true" else "0.0"
        try:
            return repr(float(first))
        except ValueError:
            return "-"

    for v in md.modelVariables:
        lines.append(f"var {v.valueReference} {code.get(v.type, 'F')} {_count3(v, by_vr)} {v.causality} "
                     f"{v.variability} {num(v.start)} {num(v.min)} {num(v.max)}")
    path.write_text("\n".join(lines) + "\n")
    return path


def summary(out: str, tag="SUMMARY") -> dict:
    line = next((ln for ln in out.splitlines() if ln.startswith(tag + " ")), None)
    assert line is not None, f"no {tag} line in:\n{out[-3000:]}"
    return dict(re.findall(r"(\w+)=(\S+)", line))


def failures(out: str, limit=30) -> str:
    lines = [ln for ln in out.splitlines() if ln.startswith("FAIL") and "state_leak" not in ln]
    return "\n".join(lines[:limit])


def strict_state_leaks() -> list[str]:
    return ["--strict-state-leaks"] if os.environ.get("RNSFMU_FUZZ_STRICT_STATE_LEAKS") == "1" else []


# ----------------------------------------------------------------- fixtures

@pytest.fixture(scope="session")
def fuzz_cache(request) -> Path:
    """A persistent folder of this test file's own (pytest's cache; never build/)."""
    return Path(request.config.cache.mkdir("rnsfmu_fuzz"))


@pytest.fixture(scope="session")
def fuzz_fmus(fmus) -> dict[str, Path]:
    """model identifier -> built FMU folder (sources/, modelDescription.xml, binaries/): the session's planar FMUs
    (conftest's ``fmus``, build/fmus; the builder keeps each one's folder beside its .fmu), not built again."""
    return {mid: fmu.with_suffix("") for mid, fmu in fmus.items()}


def build_harness(cache: Path, flags: list[str], tag: str, fmi: int = 2) -> Path:
    source, headers = (HARNESS, header_dir()) if fmi == 2 else (HARNESS3, FMI3_HEADERS)
    key = digest(source.read_bytes(), (HERE / "fuzz" / "fuzz_common.h").read_bytes(), flags, cc_version(),
                 *(p.read_bytes() for p in sorted(headers.glob(f"fmi{fmi}*.h"))))
    exe = cache / f"{source.stem}-{tag}-{key}"
    with locked(cache / "harness.lock"):
        if not exe.is_file():
            tmp = exe.with_suffix(".tmp")
            compile_or_fail([CC, *STRICT, *flags, "-I", headers, source, "-o", tmp, "-ldl", "-lm"],
                            f"compiling the fuzz harness {source.name} ({tag})")
            os.replace(tmp, exe)
    return exe


@pytest.fixture(scope="session")
def harness(fuzz_cache) -> Path:
    return build_harness(fuzz_cache, ["-O2", "-g"], "plain")


@pytest.fixture(scope="session")
def sanitizers(fuzz_cache, tmp_path_factory) -> dict:
    """Can this compiler link and run ASan+UBSan programs? Does LeakSanitizer work here?"""
    tmp = tmp_path_factory.mktemp("sanprobe")
    probe = tmp / "probe.c"
    probe.write_text("#include <stdlib.h>\nint main(int argc, char **argv) {\n"
                     "    char *volatile p = malloc(33);\n    (void)argv;\n"
                     "    if (argc > 1) p = 0; else free(p);\n    return 0;\n}\n")
    exe = tmp / "probe"
    r = run([CC, *SAN, "-g", probe, "-o", exe])
    if r.returncode != 0:
        pytest.skip(f"{CC} cannot link an ASan/UBSan program: {(r.stderr or r.stdout).strip()[:300]}")
    env = {**os.environ, "ASAN_OPTIONS": "detect_leaks=0"}
    r = run([exe], env=env, timeout=60)
    if r.returncode != 0:
        pytest.skip(f"an ASan program does not run here: {r.stderr.strip()[:300]}")
    env = {**os.environ, "ASAN_OPTIONS": "detect_leaks=1"}
    r = run([exe, "leak"], env=env, timeout=60)
    if "detected memory leaks" in r.stderr:
        lsan, why = True, ""
    elif "LeakSanitizer has encountered a fatal error" in r.stderr or "ptrace" in r.stderr.lower():
        lsan, why = False, "LeakSanitizer cannot run here (ptrace / container): " + r.stderr.strip()[:200]
    else:
        lsan, why = False, "LeakSanitizer did not report a deliberate leak: " + r.stderr.strip()[:200]
    return {"lsan": lsan, "lsan_reason": why}


def san_env(sanitizers) -> dict:
    leaks = 1 if sanitizers["lsan"] else 0
    return {**os.environ, **{k: v.format(leaks=leaks) for k, v in SAN_ENV.items()}}


@pytest.fixture(scope="session")
def san_harness(fuzz_cache, sanitizers) -> Path:
    return build_harness(fuzz_cache, SAN_WRAPPER, "asan")


@pytest.fixture(scope="session")
def harness3(fuzz_cache) -> Path:
    return build_harness(fuzz_cache, ["-O2", "-g"], "plain", fmi=3)


@pytest.fixture(scope="session")
def san_harness3(fuzz_cache, sanitizers) -> Path:
    return build_harness(fuzz_cache, SAN_WRAPPER, "asan", fmi=3)


@pytest.fixture(scope="session")
def fuzz_fmus3() -> dict[str, Path]:
    """model identifier -> built FMI 3.0 FMU folder (those of tests/test_fmi3.py: the builder's cache is
    content-hashed and locked, so both share one build)."""
    from rnsfmu.fmu.models import build_all
    return {mid: fmu.with_suffix("") for mid, fmu in build_all(FMU3_DIR, fmi_version=3).items()}


@pytest.fixture(scope="session")
def san_fmus3(fuzz_cache, fuzz_fmus3, sanitizers) -> dict[str, Path]:
    """model identifier -> sanitized .so of the FMI 3.0 FMU (the core and the FMI 3.0 face under ASan+UBSan)."""
    with locked(fuzz_cache / "asan.lock"):
        with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
            futures = {mid: pool.submit(build_sanitized, fuzz_cache, d) for mid, d in fuzz_fmus3.items()}
            return {mid: f.result() for mid, f in futures.items()}


def build_sanitized(cache: Path, fmu_dir: Path) -> Path:
    """fmu_dir/sources/*.c -> a sanitized .so, cached by the content of the sources."""
    src = fmu_dir / "sources"
    files = sorted(src.iterdir())
    key = digest(cc_version(), SAN_WRAPPER, SAN_GENERATED, *(f.name.encode() + f.read_bytes() for f in files))
    so = cache / "asan" / f"{fmu_dir.name}-{key}.so"
    if so.is_file():
        return so
    so.parent.mkdir(parents=True, exist_ok=True)
    work = cache / "asan" / f"{fmu_dir.name}-{key}.{os.getpid()}.d"
    work.mkdir(exist_ok=True)
    objs = []
    for c in (f for f in files if f.suffix == ".c"):
        flags = SAN_WRAPPER if c.name in ("cosimulation.c", "fmi2Functions.c", "fmi3Functions.c") else SAN_GENERATED
        obj = work / (c.stem + ".o")
        compile_or_fail([CC, *flags, "-fPIC", "-I", src, "-c", c, "-o", obj], f"sanitizer build of {c.name}")
        objs.append(obj)
    tmp = work / so.name
    compile_or_fail([CC, *SAN_WRAPPER, "-shared", "-fPIC", "-o", tmp, *objs, "-lm"], f"linking {so.name}")
    os.replace(tmp, so)
    shutil.rmtree(work, ignore_errors=True)
    return so


@pytest.fixture(scope="session")
def san_fmus(fuzz_cache, fuzz_fmus, sanitizers) -> dict[str, Path]:
    """model identifier -> sanitized .so (built once per session, two at a time)."""
    t0 = time.perf_counter()
    with locked(fuzz_cache / "asan.lock"):
        with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
            futures = {mid: pool.submit(build_sanitized, fuzz_cache, d) for mid, d in fuzz_fmus.items()}
            out = {mid: f.result() for mid, f in futures.items()}
    print(f"\n[fuzz] sanitizer builds ready in {time.perf_counter() - t0:.1f} s")
    return out


def spec_for(tmp_path_factory, mid: str, fmu_dir: Path, library: Path, tag: str) -> Path:
    d = tmp_path_factory.mktemp(f"spec-{tag}")
    return write_spec(d / f"{mid}.spec", fmu_dir, library)


MIDS = ["rnsfmu_plant", "rnsfmu_rns_controller", "rnsfmu_os_controller", "rnsfmu_trajectory"]


def fuzz(exe: Path, spec: Path, count: int, timeout_s: int, env=None, extra=()) -> tuple[subprocess.CompletedProcess, dict]:
    cmd = [exe, spec, "--seed", BASE_SEED, "--count", count, "--timeout", timeout_s, *strict_state_leaks(), *extra]
    r = run(cmd, env=env, timeout=3600)
    return r, summary(r.stdout)


def report(tag, mid, s: dict, out: str):
    print(f"\n[fuzz {tag}] {mid}: sequences={s['sequences']} calls={s['calls']} time={s['time']} "
          f"crashes={s['crashes']} hangs={s['hangs']} leaks={s['leaks']} state_leaks={s['state_leaks']} "
          f"log_violations={s['log_violations']} bad_frees={s['bad_frees']} slowest_call={s['slowest_call']}")
    if float(s["slowest_call"].split("s(")[0]) > 1.0:
        print(f"[fuzz {tag}] {mid}: WARNING a single call took {s['slowest_call']}")
    f = failures(out, 10)
    if f:
        print(f)


# -------------------------------------------------------------------- tests

@pytest.mark.parametrize("mid", MIDS)
def test_fuzz(mid, harness, fuzz_fmus, tmp_path_factory, long_mode):
    d = fuzz_fmus[mid]
    spec = spec_for(tmp_path_factory, mid, d, d / "binaries" / "linux64" / f"{mid}.so", "plain")
    r, s = fuzz(harness, spec, PLAIN_COUNT[long_mode], 20)
    report("plain", mid, s, r.stdout)
    assert r.returncode == 0, (f"{failures(r.stdout)}\n{r.stderr[-3000:]}\nspec: {spec}\n"
                               f"reproduce: {harness} {spec} --seed N --count 1 --trace")
    assert int(s["calls"]) > 10 * PLAIN_COUNT[long_mode]


@pytest.mark.slow
@pytest.mark.parametrize("mid", MIDS)
def test_sanitizer_normal_run(mid, san_harness, san_fmus, fuzz_fmus, sanitizers, tmp_path_factory):
    spec = spec_for(tmp_path_factory, mid, fuzz_fmus[mid], san_fmus[mid], "asan")
    r = run([san_harness, spec, "--normal", SAN_STEPS], env=san_env(sanitizers), timeout=600)
    s = summary(r.stdout, "NORMAL")
    print(f"\n[fuzz asan normal run] {mid}: steps={s['steps']} calls={s['calls']} time={s['time']} "
          f"log_messages={s['log_messages']}")
    assert not any(m in r.stderr for m in SAN_MARKERS), r.stderr[-6000:]
    assert r.returncode == 0 and s["failures"] == "0", r.stdout[-3000:] + r.stderr[-3000:]


@pytest.mark.slow
@pytest.mark.parametrize("mid", MIDS)
def test_sanitizer_fuzz(mid, san_harness, san_fmus, fuzz_fmus, sanitizers, tmp_path_factory, long_mode):
    spec = spec_for(tmp_path_factory, mid, fuzz_fmus[mid], san_fmus[mid], "asan")
    r, s = fuzz(san_harness, spec, SAN_COUNT[long_mode], 120, env=san_env(sanitizers))
    report("asan", mid, s, r.stdout)
    if not sanitizers["lsan"]:
        print(f"[fuzz asan] leak part skipped: {sanitizers['lsan_reason']}")
    assert not any(m in r.stderr for m in SAN_MARKERS), (failures(r.stdout) + "\n" + r.stderr[-8000:]
                                                          + f"\nspec: {spec}")
    assert r.returncode == 0, (f"{failures(r.stdout)}\n{r.stderr[-3000:]}\nspec: {spec}\n"
                               f"reproduce: {san_harness} {spec} --seed N --count 1 --trace")


# ------------------------------------------- the FMI 3.0 face (tests/fuzz/fmi3_fuzz.c)

def spec3_for(tmp_path_factory, mid: str, fmu_dir: Path, library: Path, tag: str) -> Path:
    d = tmp_path_factory.mktemp(f"spec3-{tag}")
    return write_spec3(d / f"{mid}.spec", fmu_dir, library)


@pytest.mark.slow
@pytest.mark.parametrize("mid", MIDS)
def test_fuzz_fmi3(mid, harness3, fuzz_fmus3, tmp_path_factory, long_mode):
    """The FMI 3.0 face under random call sequences (Co-Simulation and Model Exchange): no crash, no hang, every
    log message a string with a known instanceEnvironment."""
    d = fuzz_fmus3[mid]
    spec = spec3_for(tmp_path_factory, mid, d, d / "binaries" / "linux64" / f"{mid}.so", "plain")
    r = run([harness3, spec, "--seed", BASE_SEED, "--count", PLAIN_COUNT[long_mode], "--timeout", 20], timeout=3600)
    s = summary(r.stdout)
    print(f"\n[fuzz fmi3 plain] {mid}: " + " ".join(f"{k}={v}" for k, v in s.items()))
    assert r.returncode == 0, (f"{failures(r.stdout)}\n{r.stderr[-3000:]}\nspec: {spec}\n"
                               f"reproduce: {harness3} {spec} --seed N --count 1 --trace")
    # deep enough: more than ten calls a sequence, a fifth of them accepted
    assert int(s["calls"]) > 10 * PLAIN_COUNT[long_mode] and int(s["ok"]) > int(s["calls"]) // 5, s


@pytest.mark.slow
@pytest.mark.parametrize("mid", MIDS)
def test_sanitizer_normal_run_fmi3(mid, san_harness3, san_fmus3, fuzz_fmus3, sanitizers, tmp_path_factory):
    """A plausible FMI 3.0 run (Co-Simulation, and Model Exchange with explicit Euler) of SAN_STEPS steps under
    ASan+UBSan: every call fmi3OK, no sanitizer report."""
    spec = spec3_for(tmp_path_factory, mid, fuzz_fmus3[mid], san_fmus3[mid], "asan")
    r = run([san_harness3, spec, "--normal", SAN_STEPS], env=san_env(sanitizers), timeout=600)
    s = summary(r.stdout, "NORMAL")
    print(f"\n[fuzz fmi3 asan normal run] {mid}: " + " ".join(f"{k}={v}" for k, v in s.items()))
    assert not any(m in r.stderr for m in SAN_MARKERS), r.stderr[-6000:]
    assert r.returncode == 0 and s["failures"] == "0", r.stdout[-3000:] + r.stderr[-3000:]


@pytest.mark.slow
@pytest.mark.parametrize("mid", MIDS)
def test_sanitizer_fuzz_fmi3(mid, san_harness3, san_fmus3, fuzz_fmus3, sanitizers, tmp_path_factory, long_mode):
    """The FMI 3.0 fuzzer against the sanitized FMU: no ASan/UBSan report (LeakSanitizer at each child's exit
    where it works here: FMI 3.0 has no memory callbacks to count)."""
    spec = spec3_for(tmp_path_factory, mid, fuzz_fmus3[mid], san_fmus3[mid], "asan")
    r = run([san_harness3, spec, "--seed", BASE_SEED, "--count", SAN_COUNT[long_mode], "--timeout", 120],
            env=san_env(sanitizers), timeout=3600)
    s = summary(r.stdout)
    print(f"\n[fuzz fmi3 asan] {mid}: " + " ".join(f"{k}={v}" for k, v in s.items()))
    assert not any(m in r.stderr for m in SAN_MARKERS), (failures(r.stdout) + "\n" + r.stderr[-8000:]
                                                          + f"\nspec: {spec}")
    assert r.returncode == 0, (f"{failures(r.stdout)}\n{r.stderr[-3000:]}\nspec: {spec}\n"
                               f"reproduce: {san_harness3} {spec} --seed N --count 1 --trace")


BROKEN_FMU3 = r"""
/* A deliberately broken FMI 3.0 FMU: the calls the fuzzer needs, one defect per -D flag. */
#include <stdlib.h>
#include "fmi3Functions.h"

typedef struct { fmi3LogMessageCallback log; fmi3InstanceEnvironment env; double t; } Inst;

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String res, fmi3Boolean visible,
                                         fmi3Boolean logging, fmi3Boolean event_mode, fmi3Boolean early,
                                         const fmi3ValueReference req[], size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback upd)
{
    Inst *S;
    (void)name; (void)token; (void)res; (void)visible; (void)logging; (void)event_mode; (void)early;
    (void)req; (void)nreq; (void)upd;
    S = calloc(1, sizeof *S);
    if (S != NULL) { S->log = log; S->env = env; }
    return S;
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no, fmi3Boolean *ev,
                      fmi3Boolean *term, fmi3Boolean *early, fmi3Float64 *last)
{
    Inst *S = c;
    (void)t; (void)no; (void)ev; (void)term; (void)early; (void)last;
    if (S == NULL) return fmi3Error;
#ifdef BROKEN_CRASH
    if (h > 0.0) {
        volatile int *p = NULL;
        *p = 1; /* the defect */
    }
#endif
#ifdef BROKEN_HANG
    if (h > 0.0)
        for (;;) { }
#endif
#ifdef BROKEN_LOG
    if (h > 0.0 && S->log != NULL)
        S->log(S->env, fmi3Error, "logStatusError", NULL);
#endif
    S->t += h;
    return fmi3OK;
}
"""

BROKEN_SPEC3 = """library {so}
token {{broken}}
experiment 0.0 1.0 0.01
me 0
states 0
category logStatusError
var 0 F 1 independent continuous - - -
var 1 F 1 input continuous 0.0 - -
var 2 F 1 output continuous - - -
"""


@pytest.mark.parametrize("kind,what", [("crash", "crashes"), ("hang", "hangs"), ("log", "log_violations")])
def test_fmi3_fuzzer_finds_defects(kind, what, harness3, tmp_path):
    """The FMI 3.0 fuzzer is real: a crash, a hang, a NULL log message of a broken FMU fail the run, each with the
    seed that reproduces it."""
    (tmp_path / "broken.c").write_text(BROKEN_FMU3)
    so = tmp_path / f"broken_{kind}.so"
    compile_or_fail([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O0", "-fPIC", "-shared",
                     f"-DBROKEN_{kind.upper()}", "-I", FMI3_HEADERS, tmp_path / "broken.c", "-o", so],
                    f"building the broken FMI 3.0 FMU ({kind})")
    spec = tmp_path / "broken.spec"
    spec.write_text(BROKEN_SPEC3.format(so=so))
    r = run([harness3, spec, "--seed", BASE_SEED, "--count", 20 if kind != "hang" else 3, "--timeout",
             10 if kind != "hang" else 1, *(["--fork-each"] if kind == "hang" else [])], timeout=600)
    s = summary(r.stdout)
    assert r.returncode == 1 and int(s[what]) > 0, r.stdout
    seeds = [int(m) for m in re.findall(rf"^FAIL {kind} seed=(\d+)", r.stdout, re.M)]
    assert seeds, r.stdout
    if kind == "crash":   # one number reproduces it, in a fresh process
        again = run([harness3, spec, "--seed", seeds[0], "--count", 1])
        assert again.returncode == 1 and f"FAIL crash seed={seeds[0]}" in again.stdout, again.stdout


def test_leak_sanitizer(sanitizers):
    """The leak part of the sanitizer runs (LeakSanitizer at process exit) is active."""
    if not sanitizers["lsan"]:
        pytest.skip(sanitizers["lsan_reason"])


# ------------------------------------------------- the fuzzer is real

BROKEN_FMU = r"""
/* A deliberately broken FMU: only the calls the fuzzer needs, one defect per -D flag. */
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

typedef struct { const fmi2CallbackFunctions *cb; double t; void *extra; } Inst;

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    Inst *S;
    (void)name; (void)type; (void)guid; (void)res; (void)visible; (void)logging;
    if (cb == NULL || cb->allocateMemory == NULL || cb->freeMemory == NULL)
        return NULL;
    S = cb->allocateMemory(1, sizeof *S);
    if (S == NULL)
        return NULL;
    S->cb = cb;
#ifdef BROKEN_LEAK
    S->extra = cb->allocateMemory(1, 16); /* never freed */
#endif
    return S;
}

void fmi2FreeInstance(fmi2Component c)
{
    Inst *S = c;
    if (S != NULL)
        S->cb->freeMemory(S);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real t0, fmi2Boolean d, fmi2Real e)
{
    (void)a; (void)b; (void)d; (void)e;
    if (c == NULL) return fmi2Error;
    ((Inst *)c)->t = t0;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no)
{
    Inst *S = c;
    (void)t; (void)no;
    if (S == NULL) return fmi2Error;
#ifdef BROKEN_CRASH
    if (h > 0.0) {
        volatile int *p = NULL;
        *p = 1; /* the defect */
    }
#endif
#ifdef BROKEN_HANG
    if (h > 0.0)
        for (;;) { }
#endif
#ifdef BROKEN_OVERFLOW
    if (h > 0.0)
        ((volatile char *)S)[sizeof *S + 8] = 1; /* heap buffer overflow: ASan */
#endif
#ifdef BROKEN_UB
    if (h > 0.0) {
        volatile int big = 2147483647, one = h > 0.0;
        big += one; /* signed overflow: UBSan */
    }
#endif
#ifdef BROKEN_LOG
    if (h > 0.0 && S->cb->logger != NULL)
        S->cb->logger(S->cb->componentEnvironment, "broken", fmi2Error, "logStatusError", NULL);
#endif
    S->t += h;
    return fmi2OK;
}
"""

BROKEN_SPEC = """library {so}
guid {{broken}}
experiment 0.0 1.0 0.01
category logStatusError
var 0 R input continuous 0.0 - -
var 1 R output continuous - - -
"""


@pytest.fixture(scope="session")
def broken(tmp_path_factory):
    """kind -> spec of the broken FMU with that defect."""
    d = tmp_path_factory.mktemp("broken")
    (d / "broken.c").write_text(BROKEN_FMU)
    out = {}
    for kind in ("crash", "hang", "leak", "log"):
        so = d / f"broken_{kind}.so"
        compile_or_fail([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O0", "-fPIC", "-shared",
                         f"-DBROKEN_{kind.upper()}", "-I", header_dir(), d / "broken.c", "-o", so],
                        f"building the broken FMU ({kind})")
        out[kind] = d / f"broken_{kind}.spec"
        out[kind].write_text(BROKEN_SPEC.format(so=so))
    return out


def _seeds(out: str, kind: str) -> list[int]:
    return [int(m) for m in re.findall(rf"^FAIL {kind} seed=(\d+)", out, re.M)]


def test_fuzzer_reports_a_crash_with_its_seed(harness, broken):
    r, s = fuzz(harness, broken["crash"], 40, 10)
    assert r.returncode == 1 and int(s["crashes"]) > 0, r.stdout
    seeds = _seeds(r.stdout, "crash")
    assert len(seeds) == int(s["crashes"]) and "signal 11" in r.stdout, r.stdout
    assert "NOT reproduced" not in r.stdout
    # one number reproduces it, in a fresh process
    again = run([harness, broken["crash"], "--seed", seeds[0], "--count", 1])
    assert again.returncode == 1 and _seeds(again.stdout, "crash") == [seeds[0]], again.stdout
    print(f"\n[fuzz] broken FMU: {s['crashes']} crashing sequences of 40, first seed {seeds[0]}")


def test_fuzzer_reports_a_hang(harness, broken):
    r, s = fuzz(harness, broken["hang"], 3, 1, extra=["--fork-each"])
    assert r.returncode == 1 and int(s["hangs"]) > 0 and _seeds(r.stdout, "hang"), r.stdout


def test_fuzzer_reports_a_leak(harness, broken):
    r, s = fuzz(harness, broken["leak"], 20, 10)
    assert r.returncode == 1 and int(s["leaks"]) > 0 and _seeds(r.stdout, "leak"), r.stdout


def test_fuzzer_checks_log_messages(harness, broken):
    r, s = fuzz(harness, broken["log"], 20, 10)
    assert r.returncode == 1 and int(s["log_violations"]) > 0, r.stdout
    assert "message is NULL" in r.stdout


@pytest.mark.parametrize("kind,marker", [("overflow", "heap-buffer-overflow"),
                                         ("ub", "signed integer overflow")])
def test_sanitizer_fuzz_catches(kind, marker, san_harness, sanitizers, tmp_path):
    """A sanitizer report inside a sequence fails the run with the seed."""
    so = tmp_path / f"broken_{kind}.so"
    (tmp_path / "broken.c").write_text(BROKEN_FMU)
    compile_or_fail([CC, *SAN_WRAPPER, "-fPIC", "-shared", f"-DBROKEN_{kind.upper()}", "-I", header_dir(),
                     tmp_path / "broken.c", "-o", so], f"building the broken FMU ({kind})")
    spec = tmp_path / "broken.spec"
    spec.write_text(BROKEN_SPEC.format(so=so))
    r, s = fuzz(san_harness, spec, 5, 30, env=san_env(sanitizers))
    assert r.returncode == 1 and int(s["crashes"]) > 0 and _seeds(r.stdout, "crash"), r.stdout
    assert marker in r.stderr, r.stderr[-3000:]
