"""Binaries for linux64, win64 and darwin64 from the same sources (issue 14 item 1).

* the compiler table: names, the build hash per platform, a platform without a compiler skipped with a
  note (and `rnsfmu build --platforms` refusing when nothing is left);
* the format of each binary of the trajectory FMU (built once for every platform this machine can build):
  ELF / PE32+ / universal Mach-O, the architecture(s), exactly the FMI 2.0 co-simulation functions exported,
  no library but the C runtime, the arm64 slice signed; read by fmu.binformat and, where the machine has
  them, cross-checked with binutils' objdump (PE) and llvm-nm (Mach-O);
* the checks are real: writable globals in COFF and Mach-O objects, a DLL exporting everything;
* the full planar set in build/fmus (reused: .ci/run's `rnsfmu build` makes every platform), each binary
  checked, and under wine (where installed) every win64 FMU's default run equal to its linux64 run
  (1e-12), through the same small C driver compiled for both.

Cross builds are slow the first time (zig builds its C runtimes into its cache, ~1 min per target); later
builds are cached by content: the FMU by build.sha256, the objects by zig's own cache."""
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest

from rnsfmu.fmu import binformat, builder
from rnsfmu.fmu.models import trajectory_spec

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "build" / "fmus"
AVAILABLE = builder.available_platforms()
CROSS = [p for p in AVAILABLE if p != "linux64"]
NEEDS_CROSS = pytest.mark.skipif(not CROSS, reason="no cross compiler on this machine: pip install 'rnsfmu[cross]'")


def _wine() -> str | None:
    for name in ("wine64", "wine"):
        if shutil.which(name):
            return shutil.which(name)
    return "/usr/lib/wine/wine64" if Path("/usr/lib/wine/wine64").is_file() else None


@pytest.fixture(scope="session")
def traj(tmp_path_factory):
    """The trajectory FMU with a binary for every platform this machine can build, unzipped."""
    out = tmp_path_factory.mktemp("platforms")
    fmu = builder.build_fmu(trajectory_spec(), FMU_DIR, platforms=AVAILABLE)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(out / "unzipped")
    return out / "unzipped"


def _binary(root: Path, platform: str) -> Path:
    files = list((root / "binaries" / platform).iterdir())
    assert len(files) == 1, files
    return files[0]


# ------------------------------------------------------------------ the table and the hash

def test_platform_names_and_table():
    assert builder.parse_platforms(None) == builder.PLATFORMS == ("linux64", "win64", "darwin64")
    assert builder.parse_platforms("win64, linux64,win64") == ("win64", "linux64")
    with pytest.raises(builder.BuildError, match="aarch64-darwin"):
        builder.parse_platforms("linux64,aarch64-darwin")
    assert "linux64" in AVAILABLE
    for p in AVAILABLE:
        tc = builder.toolchain(p)
        assert tc.platform == p and tc.targets
    if "darwin64" in AVAILABLE:
        assert [t.arch for t in builder.toolchain("darwin64").targets] == ["x86_64", "arm64"]


@NEEDS_CROSS
def test_hash_includes_platforms():
    spec = trajectory_spec()
    one = builder.input_hash(spec, "-O2", ("linux64",))
    assert one == builder.input_hash(spec, "-O2")
    assert builder.input_hash(spec, "-O2", ("linux64", CROSS[0])) != one
    assert builder.input_hash(spec, "-O2", ("linux64", CROSS[0])) == builder.input_hash(spec, "-O2", (CROSS[0], "linux64"))


def _no_cross(monkeypatch):
    monkeypatch.setattr(builder, "_zig", lambda: None)
    real_which = shutil.which
    monkeypatch.setattr(builder.shutil, "which", lambda n, *a, **k: None if "mingw" in n else real_which(n, *a, **k))
    monkeypatch.setattr(builder, "_toolchain_cache", {})
    monkeypatch.setattr(builder, "_noted", set())


def test_missing_cross_compiler_is_skipped_with_a_note(monkeypatch, capsys, tmp_path):
    _no_cross(monkeypatch)
    assert builder.available_platforms() == ["linux64"]
    fmu = builder.build_fmu(trajectory_spec(), tmp_path, platforms=builder.PLATFORMS)
    err = capsys.readouterr().err
    assert "win64 skipped: no cross compiler" in err and "darwin64 skipped" in err
    assert len([ln for ln in err.splitlines() if "skipped" in ln]) == 2      # one line each
    with zipfile.ZipFile(fmu) as z:
        assert sorted(n for n in z.namelist() if n.startswith("binaries/")) == ["binaries/linux64/rnsfmu_trajectory.so"]
    assert (tmp_path / "rnsfmu_trajectory" / "build.sha256").read_text().split("\n")[1].startswith("linux64 ")


def test_cli_platforms_refused_or_unknown(monkeypatch, capsys, tmp_path):
    from rnsfmu.cli import main
    _no_cross(monkeypatch)
    assert main(["build", "--out", str(tmp_path), "--platforms", "win64,darwin64"]) == 2
    err = capsys.readouterr().err
    assert "win64 skipped" in err and "none of the platforms win64, darwin64 can be built" in err
    assert main(["build", "--out", str(tmp_path), "--platforms", "win32"]) == 2
    assert "unknown platform(s) win32" in capsys.readouterr().err
    assert not (tmp_path / "fmus").exists()


# ------------------------------------------------------------------ the binaries of the trajectory FMU

EXPECTED = {"linux64": ("elf", ["x86_64"]), "win64": ("pe", ["x86_64"]), "darwin64": ("macho", ["x86_64", "arm64"])}


@pytest.mark.slow
@pytest.mark.parametrize("platform", builder.PLATFORMS)
def test_binary_format_exports_and_dependencies(traj, platform):
    if platform not in AVAILABLE:
        pytest.skip(f"{platform}: {builder.MISSING_HINT[platform]}")
    path = _binary(traj, platform)
    assert path.name == "rnsfmu_trajectory" + builder.EXTENSIONS[platform]
    b = binformat.inspect(path)
    fmt, arches = EXPECTED[platform]
    assert (b.format, b.arches) == (fmt, arches)
    for s in b.slices:
        assert s.kind == "shared"
        fmi = sorted(e for e in s.exports if e.startswith("fmi2"))
        assert fmi == sorted(builder.FMI2_FUNCTIONS), (s.arch, fmi)
        assert set(s.exports) - set(fmi) <= builder._LINKER_SYMBOLS[fmt]
        assert s.libraries and all(builder._ALLOWED_LIBRARIES[fmt](n) for n in s.libraries), s.libraries
        if fmt == "macho":
            assert s.libraries == ["/usr/lib/libSystem.B.dylib"]
            assert s.min_os == builder.MACOS_MIN
            assert s.signed or s.arch != "arm64"
    builder.check_binary(path, platform)       # the build's own check agrees


@pytest.mark.slow
def test_pe_exports_agree_with_objdump(traj):
    if "win64" not in AVAILABLE:
        pytest.skip("win64: " + builder.MISSING_HINT["win64"])
    dll = _binary(traj, "win64")
    r = subprocess.run(["objdump", "-p", str(dll)], capture_output=True, text=True) if shutil.which("objdump") else None
    if r is None or r.returncode != 0 or "Export Tables" not in r.stdout:
        pytest.skip("needs an objdump that reads PE (binutils with pei-x86-64)")
    table = r.stdout.split("[Ordinal/Name Pointer] Table")[1]
    names = sorted(ln.split()[-1] for ln in table.splitlines()[1:] if ln.strip().startswith("["))
    assert names == sorted(binformat.inspect(dll).slices[0].exports)
    dlls = [ln.split(":", 1)[1].strip() for ln in r.stdout.splitlines() if "DLL Name:" in ln]
    assert sorted(dlls) == sorted(binformat.inspect(dll).slices[0].libraries)


@pytest.mark.slow
def test_macho_exports_agree_with_llvm_nm(traj):
    if "darwin64" not in AVAILABLE:
        pytest.skip("darwin64: " + builder.MISSING_HINT["darwin64"])
    nm = shutil.which("llvm-nm") or next(iter(sorted(Path("/usr/bin").glob("llvm-nm-*"))), None)
    if nm is None:
        pytest.skip("llvm-nm not installed")
    dylib = _binary(traj, "darwin64")
    for s in binformat.inspect(dylib).slices:
        out = subprocess.run([str(nm), "-g", "--defined-only", "--arch", s.arch, str(dylib)],
                             capture_output=True, text=True, check=True).stdout
        names = sorted(ln.split()[-1][1:] for ln in out.splitlines() if ln.strip())
        assert names == sorted(s.exports), s.arch


# ------------------------------------------------------------------ the checks catch what they should

BAD_C = "int counter;\nstatic double buf[3];\nstatic const double ok[2] = {1, 2};\n" \
        "double use(int i) { buf[i] = ok[i]; counter++; return buf[0]; }\n"


@NEEDS_CROSS
@pytest.mark.parametrize("platform", ["win64", "darwin64"])
def test_writable_globals_found_in_cross_objects(tmp_path, platform):
    if platform not in AVAILABLE:
        pytest.skip(f"{platform}: {builder.MISSING_HINT[platform]}")
    (tmp_path / "g.c").write_text(BAD_C)
    for t in builder.toolchain(platform).targets:
        obj = tmp_path / f"g-{t.arch}.o"
        subprocess.run([*t.cc, "-O2", *t.compile_flags, "-c", str(tmp_path / "g.c"), "-o", str(obj)],
                       check=True, cwd=tmp_path)
        bad = binformat.writable_objects(obj)
        assert any("counter" in b for b in bad) and any("buf" in b for b in bad), (t.arch, bad)
        assert not any("ok" in b.split()[0] for b in bad), (t.arch, bad)


@pytest.mark.slow
@NEEDS_CROSS
@pytest.mark.parametrize("platform", ["win64", "darwin64"])
def test_check_binary_refuses_a_library_exporting_more(tmp_path, platform):
    """Without -fvisibility=hidden (Windows: without dllexport, so the linker exports everything)."""
    if platform not in AVAILABLE:
        pytest.skip(f"{platform}: {builder.MISSING_HINT[platform]}")
    (tmp_path / "g.c").write_text("double fmi2GetVersion_(void) { return 2; }\ndouble helper(double x) { return 2 * x; }\n")
    slices = []
    for t in builder.toolchain(platform).targets:
        out = tmp_path / f"lib-{t.arch}{builder.EXTENSIONS[platform]}"
        subprocess.run([*t.cc, "-shared", "-o", str(out), str(tmp_path / "g.c")], check=True, cwd=tmp_path)
        slices.append(out)
    lib = slices[0] if len(slices) == 1 else binformat.fat_macho(slices, tmp_path / "fat.dylib")
    with pytest.raises(builder.BuildError, match="exports non-FMI symbols"):
        builder.check_binary(lib, platform)


@pytest.mark.slow
def test_check_binary_refuses_the_wrong_format(traj):
    with pytest.raises(builder.BuildError, match="not pe"):
        builder.check_binary(_binary(traj, "linux64"), "win64")


# ------------------------------------------------------------------ the full set, and wine

@pytest.fixture(scope="session")
def full_set():
    """The four planar FMUs in build/fmus with every platform this machine builds (reused when
    `rnsfmu build` made them so)."""
    from rnsfmu.fmu.models import build_all
    with builder.using_platforms(AVAILABLE):
        return build_all(FMU_DIR)


@pytest.mark.slow
@NEEDS_CROSS
def test_full_set_has_every_platform(full_set):
    for mid, fmu in full_set.items():
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
        for p in AVAILABLE:
            assert f"binaries/{p}/{mid}{builder.EXTENSIONS[p]}" in names, (mid, p)
            builder.check_binary(FMU_DIR / mid / "binaries" / p / f"{mid}{builder.EXTENSIONS[p]}", p)


DRIVER_C = r"""
/* The default run of an FMI 2.0 co-simulation FMU: start values, DefaultExperiment, outputs each step. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2FunctionTypes.h"
#ifdef _WIN32
#include <windows.h>
#define LOAD(p) ((void *)LoadLibraryA(p))
#define SYM(h, n) ((void *)GetProcAddress((HMODULE)(h), n))
#else
#include <dlfcn.h>
#define LOAD(p) dlopen(p, RTLD_NOW | RTLD_LOCAL)
#define SYM(h, n) dlsym(h, n)
#endif
static void logger(fmi2ComponentEnvironment e, fmi2String name, fmi2Status s, fmi2String cat, fmi2String msg, ...) {
    va_list ap; (void)e; (void)name; (void)cat;
    va_start(ap, msg); fprintf(stderr, "[%d] ", (int)s); vfprintf(stderr, msg, ap); fprintf(stderr, "\n"); va_end(ap);
}
#define GET(T, n) T n = (T)SYM(h, #n); if (!n) { fprintf(stderr, "no %s\n", #n); return 3; }
int main(int argc, char **argv) {
    /* lib guid start stop step vr... */
    void *h; int i, n = argc - 6; long k = 0; double t, t0, t1, dt; fmi2ValueReference *vr; fmi2Real *y;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL}; fmi2Component c;
    if (argc < 7) return 2;
    h = LOAD(argv[1]); if (!h) { fprintf(stderr, "cannot load %s\n", argv[1]); return 3; }
    {
    GET(fmi2InstantiateTYPE *, fmi2Instantiate) GET(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
    GET(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
    GET(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode) GET(fmi2DoStepTYPE *, fmi2DoStep)
    GET(fmi2GetRealTYPE *, fmi2GetReal) GET(fmi2TerminateTYPE *, fmi2Terminate)
    GET(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
    t0 = atof(argv[3]); t1 = atof(argv[4]); dt = atof(argv[5]);
    vr = calloc((size_t)n, sizeof *vr); y = calloc((size_t)n, sizeof *y);
    for (i = 0; i < n; i++) vr[i] = (fmi2ValueReference)strtoul(argv[6 + i], NULL, 10);
    c = fmi2Instantiate("run", fmi2CoSimulation, argv[2], "file:///", &cb, fmi2False, fmi2False);
    if (!c) return 4;
    if (fmi2SetupExperiment(c, fmi2False, 0.0, t0, fmi2True, t1) > fmi2Warning) return 5;
    if (fmi2EnterInitializationMode(c) > fmi2Warning || fmi2ExitInitializationMode(c) > fmi2Warning) return 5;
    for (t = t0;; t = t0 + (double)(++k) * dt) {
        if (fmi2GetReal(c, vr, (size_t)n, y) > fmi2Warning) return 6;
        printf("%.17g", t); for (i = 0; i < n; i++) printf(" %.17g", y[i]); printf("\n");
        if (t >= t1 - 0.5 * dt) break;
        if (fmi2DoStep(c, t, dt, fmi2True) > fmi2Warning) return 7;
    }
    fmi2Terminate(c); fmi2FreeInstance(c);
    }
    return 0;
}
"""


def _run_args(root: Path):
    md = ElementTree.parse(root / "modelDescription.xml").getroot()
    ex = md.find("DefaultExperiment")
    vrs = [sv.get("valueReference") for sv in md.iter("ScalarVariable")
           if sv.get("causality") == "output" and sv.find("Real") is not None]
    return md.get("guid"), [ex.get("startTime", "0"), ex.get("stopTime"), ex.get("stepSize")], vrs


@pytest.fixture(scope="session")
def drivers(tmp_path_factory, full_set):
    d = tmp_path_factory.mktemp("driver")
    (d / "driver.c").write_text(DRIVER_C)
    inc = FMU_DIR / "rnsfmu_trajectory" / "sources"
    subprocess.run([builder._cc(), "-std=c99", "-O2", "-I", str(inc), "-o", str(d / "driver"), str(d / "driver.c"), "-ldl"],
                   check=True)
    t = builder.toolchain("win64").targets[0]
    subprocess.run([*t.cc, "-std=c99", "-O2", "-I", str(inc), "-o", str(d / "driver.exe"), str(d / "driver.c")],
                   check=True, cwd=d)
    return d


@pytest.mark.slow
@pytest.mark.skipif("win64" not in AVAILABLE, reason="win64: " + builder.MISSING_HINT["win64"])
@pytest.mark.skipif(_wine() is None, reason="wine not installed (Debian: apt-get install wine64)")
@pytest.mark.parametrize("mid", ["rnsfmu_trajectory", "rnsfmu_plant", "rnsfmu_rns_controller", "rnsfmu_os_controller"])
def test_win64_default_run_equals_linux64_under_wine(full_set, drivers, mid, tmp_path_factory):
    root = FMU_DIR / mid
    guid, experiment, vrs = _run_args(root)
    lin = subprocess.run([str(drivers / "driver"), str(root / "binaries" / "linux64" / f"{mid}.so"), guid,
                          *experiment, *vrs], capture_output=True, text=True, timeout=300)
    assert lin.returncode == 0, lin.stderr
    env = dict(os.environ, WINEDEBUG="-all", WINEPREFIX=str(tmp_path_factory.getbasetemp() / "wineprefix"))
    dll = "Z:" + str(root / "binaries" / "win64" / f"{mid}.dll").replace("/", "\\")
    win = subprocess.run([_wine(), str(drivers / "driver.exe"), dll, guid, *experiment, *vrs],
                         capture_output=True, text=True, timeout=600, env=env)
    assert win.returncode == 0, win.stderr[-2000:]
    a = np.loadtxt(lin.stdout.splitlines(), ndmin=2)
    b = np.loadtxt(win.stdout.splitlines(), ndmin=2)
    assert a.shape == b.shape and a.shape[0] > 1000 and a.shape[1] == len(vrs) + 1
    assert np.all(np.isfinite(a)) and np.abs(a[:, 1:]).max() > 0     # not a comparison of zeros
    if mid == "rnsfmu_trajectory":          # the others sit at their start values without connected inputs
        assert np.ptp(a[:, 1:], axis=0).max() > 0                        # outputs that move with time
    worst = float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(a))))
    print(f"\n[{mid}] win64 under wine vs linux64: {a.shape[0]} steps x {len(vrs)} outputs, worst {worst:.3g}")
    np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)
