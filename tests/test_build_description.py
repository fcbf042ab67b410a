"""``sources/buildDescription.xml`` is enough to build each FMU (issue 23 item 4).

A third-party generator reads the XML and writes a build (here: our own small one, :func:`cmake_lists`,
which knows nothing of rnsfmu): the BuildConfiguration of the platform (x86_64-linux) or the one without a
platform, its SourceFileSets (sources, IncludeDirectory, PreprocessorDefinition without the optional ones:
a shared library exports the plain names, compilerOptions, the language as the C standard) and its
Library elements (target_link_libraries). The library CMake builds from it is loaded by a small C master
that is NOT linked with the math library (dlopen, instantiate, initialize, 20 doSteps, the outputs): it
must load (a library without ``NEEDED libm`` fails with ``undefined symbol: ceil`` or the like) and step
to the same outputs as the FMU's own binary under the same master. The control: the same description
without its ``<Library>`` builds a library that does not load (so the test can fail).

FMUs: the planar FMI 2.0 ones (build/fmus), the flexible-base ones (build/fmus), the FMI 3.0 ones
(build/fmus3: every array variant's description read; the plant and RNS-C built through CMake, arrays and
scalar variant), each built unless up to date; the spatial (Panda) FMUs only when already in the cache. The
default run (``pytest -q``) builds the FMI 2.0 trajectory with and without its Library (the control; seconds);
the rest is ``slow`` (FMI 3.0 and flexible-base FMUs built, the controllers' C compiled again through CMake).
"""
from __future__ import annotations

import shutil
import subprocess
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "build" / "fmus"
FMU3_DIR = ROOT / "build" / "fmus3"
PLATFORM = "x86_64-linux"

pytestmark = pytest.mark.skipif(shutil.which("cmake") is None or shutil.which("gcc") is None,
                                reason="needs cmake and gcc")

MASTER_C = r"""
/* A master not linked with -lm: dlopen an FMU's library, instantiate it (co-simulation), initialize, take 20
 * doSteps of 1 ms and print every Float64/Real output by value reference. Usage: master 2|3 LIB GUID VR... */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <stdarg.h>
#include <string.h>

typedef void *(*alloc_t)(size_t, size_t);
typedef struct { void (*logger)(void *, const char *, int, const char *, const char *, ...);
                 alloc_t allocateMemory; void (*freeMemory)(void *); void *stepFinished; void *env; } cb2_t;

static void logger2(void *env, const char *name, int status, const char *cat, const char *msg, ...)
{
    va_list ap; (void)env; (void)cat;
    va_start(ap, msg); fprintf(stderr, "[%s %d] ", name, status); vfprintf(stderr, msg, ap); fputc('\n', stderr);
    va_end(ap);
}
static void logger3(void *env, int status, const char *cat, const char *msg)
{
    (void)env; fprintf(stderr, "[%d %s] %s\n", status, cat, msg);
}
static void *sym(void *lib, const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) { fprintf(stderr, "no symbol %s\n", name); exit(3); }
    return f;
}

int main(int argc, char **argv)
{
    int version, n = argc - 4, k, i;
    unsigned int vr[64];
    double y[64];
    void *lib, *c;
    if (argc < 4 || n > 64) return 2;
    version = atoi(argv[1]);
    for (i = 0; i < n; i++) vr[i] = (unsigned int)strtoul(argv[4 + i], NULL, 10);
    lib = dlopen(argv[2], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 10; }
    if (version == 2) {
        static cb2_t cb = {logger2, calloc, free, NULL, NULL};
        void *(*inst)(const char *, int, const char *, const char *, const cb2_t *, int, int) =
            (void *(*)(const char *, int, const char *, const char *, const cb2_t *, int, int))
            sym(lib, "fmi2Instantiate");
        int (*setup)(void *, int, double, double, int, double) =
            (int (*)(void *, int, double, double, int, double))sym(lib, "fmi2SetupExperiment");
        int (*enter)(void *) = (int (*)(void *))sym(lib, "fmi2EnterInitializationMode");
        int (*exit_)(void *) = (int (*)(void *))sym(lib, "fmi2ExitInitializationMode");
        int (*step)(void *, double, double, int) = (int (*)(void *, double, double, int))sym(lib, "fmi2DoStep");
        int (*get)(void *, const unsigned int *, size_t, double *) =
            (int (*)(void *, const unsigned int *, size_t, double *))sym(lib, "fmi2GetReal");
        void (*freei)(void *) = (void (*)(void *))sym(lib, "fmi2FreeInstance");
        c = inst("m", 1 /* fmi2CoSimulation */, argv[3], NULL, &cb, 0, 0);
        if (!c) return 11;
        if (setup(c, 0, 0.0, 0.0, 0, 0.0) || enter(c) || exit_(c)) return 12;
        for (k = 0; k < 20; k++) if (step(c, k * 1e-3, 1e-3, 1)) return 13;
        if (get(c, vr, (size_t)n, y)) return 14;
        freei(c);
    } else {
        void *(*inst)(const char *, const char *, const char *, int, int, int, int, const unsigned int *, size_t,
                      void *, void (*)(void *, int, const char *, const char *), void *) =
            (void *(*)(const char *, const char *, const char *, int, int, int, int, const unsigned int *, size_t,
                       void *, void (*)(void *, int, const char *, const char *), void *))
            sym(lib, "fmi3InstantiateCoSimulation");
        int (*enter)(void *, int, double, double, int, double) =
            (int (*)(void *, int, double, double, int, double))sym(lib, "fmi3EnterInitializationMode");
        int (*exit_)(void *) = (int (*)(void *))sym(lib, "fmi3ExitInitializationMode");
        int (*step)(void *, double, double, int, int *, int *, int *, double *) =
            (int (*)(void *, double, double, int, int *, int *, int *, double *))sym(lib, "fmi3DoStep");
        int (*get)(void *, const unsigned int *, size_t, double *, size_t) =
            (int (*)(void *, const unsigned int *, size_t, double *, size_t))sym(lib, "fmi3GetFloat64");
        void (*freei)(void *) = (void (*)(void *))sym(lib, "fmi3FreeInstance");
        int e, term, early;   /* fmi3Boolean is bool: one byte, read back as int below only for zero */
        double last;
        c = inst("m", argv[3], NULL, 0, 0, 0, 0, NULL, 0, NULL, logger3, NULL);
        if (!c) return 11;
        if (enter(c, 0, 0.0, 0.0, 0, 0.0) || exit_(c)) return 12;
        for (k = 0; k < 20; k++) if (step(c, k * 1e-3, 1e-3, 1, &e, &term, &early, &last)) return 13;
        if (get(c, vr, (size_t)n, y, (size_t)n)) return 14;
        freei(c);
    }
    for (i = 0; i < n; i++) printf("%.17g\n", y[i]);
    return 0;
}
"""


def cmake_lists(build_description: Path, platform: str = PLATFORM, libraries: bool = True) -> str:
    """A CMakeLists.txt for the shared library of the FMU, from its buildDescription.xml alone."""
    root = ET.parse(build_description).getroot()
    configs = root.findall("BuildConfiguration")
    chosen = ([c for c in configs if c.get("platform") == platform]
              or [c for c in configs if c.get("platform") is None])
    assert chosen, f"no BuildConfiguration for {platform} nor one without a platform"
    bc = chosen[0]
    mid = bc.get("modelIdentifier")
    lines = ["cmake_minimum_required(VERSION 3.13)", f"project({mid} C)"]
    objects = []
    for k, fs in enumerate(bc.findall("SourceFileSet")):
        lib = f"set{k}"
        objects.append(lib)
        srcs = " ".join(f'"${{SRC}}/{f.get("name")}"' for f in fs.findall("SourceFile"))
        lines.append(f"add_library({lib} OBJECT {srcs})")
        lines.append(f"set_target_properties({lib} PROPERTIES POSITION_INDEPENDENT_CODE ON)")
        lang = fs.get("language") or ""
        if lang.upper().startswith("C") and lang[1:].isdigit():
            lines.append(f"set_target_properties({lib} PROPERTIES C_STANDARD {lang[1:]} C_STANDARD_REQUIRED ON)")
        dirs = " ".join(f'"${{SRC}}/{d.get("name")}"' for d in fs.findall("IncludeDirectory"))
        lines.append(f'target_include_directories({lib} PRIVATE "${{SRC}}" {dirs})')
        for d in fs.findall("PreprocessorDefinition"):
            if d.get("optional") in ("true", "1"):
                continue   # optional: not for a shared library (here: the function prefix of static linking)
            lines.append(f"target_compile_definitions({lib} PRIVATE {d.get('name')}"
                         + (f"={d.get('value')})" if d.get("value") is not None else ")"))
        if fs.get("compilerOptions"):
            lines.append(f"separate_arguments(opts{k} UNIX_COMMAND \"{fs.get('compilerOptions')}\")")
            lines.append(f"target_compile_options({lib} PRIVATE ${{opts{k}}})")
    lines.append(f"add_library({mid} SHARED " + " ".join(f"$<TARGET_OBJECTS:{o}>" for o in objects) + ")")
    lines.append(f'set_target_properties({mid} PROPERTIES PREFIX "")')
    libs = [lib.get("name") for lib in bc.findall("Library")] if libraries else []
    if libs:
        lines.append(f"target_link_libraries({mid} PRIVATE {' '.join(libs)})")
    return "\n".join(lines) + "\n"


def cmake_build(fmu: Path, work: Path, libraries: bool = True) -> Path:
    """Extract sources/ of the FMU, write CMakeLists.txt from its buildDescription.xml, build; the library."""
    src = work / "sources"
    with zipfile.ZipFile(fmu) as z:
        for name in z.namelist():
            if name.startswith("sources/") and not name.endswith("/"):
                (src / name[len("sources/"):]).parent.mkdir(parents=True, exist_ok=True)
                (src / name[len("sources/"):]).write_bytes(z.read(name))
    proj = work / "project"
    proj.mkdir(parents=True)
    (proj / "CMakeLists.txt").write_text(f'set(SRC "{src}")\n' + cmake_lists(src / "buildDescription.xml",
                                                                             libraries=libraries))
    bld = work / "cmake-build"
    for cmd in (["cmake", "-S", str(proj), "-B", str(bld)], ["cmake", "--build", str(bld)]):
        r = subprocess.run(cmd, capture_output=True, text=True)
        assert r.returncode == 0, f"{' '.join(cmd)}\n{r.stdout[-3000:]}{r.stderr[-3000:]}"
    mid = ET.parse(src / "buildDescription.xml").getroot().find("BuildConfiguration").get("modelIdentifier")
    return bld / f"{mid}.so"


@pytest.fixture(scope="module")
def master(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("master")
    (d / "master.c").write_text(MASTER_C)
    exe = d / "master"
    r = subprocess.run(["gcc", "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-Wall", "-Werror", str(d / "master.c"),
                        "-ldl", "-o", str(exe)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "libm." not in _needed(exe), "the master must not load the math library itself"
    return exe


def _needed(path: Path) -> str:
    r = subprocess.run(["readelf", "-d", str(path)], capture_output=True, text=True) if shutil.which("readelf") \
        else subprocess.run(["objdump", "-p", str(path)], capture_output=True, text=True)
    return "\n".join(ln for ln in r.stdout.splitlines() if "NEEDED" in ln)


def _outputs(fmu: Path) -> tuple[int, str, list[str]]:
    """(FMI version, GUID or instantiation token, value references of the Float64/Real outputs)."""
    import fmpy
    md = fmpy.read_model_description(str(fmu))
    version = 3 if md.fmiVersion.startswith("3") else 2
    vrs = [str(v.valueReference) for v in md.modelVariables if v.causality == "output"
           and v.type in ("Real", "Float64") and not v.dimensions]
    return version, md.guid, vrs


def _run_master(master: Path, lib: Path, fmu: Path):
    version, guid, vrs = _outputs(fmu)
    return subprocess.run([str(master), str(version), str(lib), guid, *vrs], capture_output=True, text=True)


def _check(fmu: Path, work: Path, master: Path):
    lib = cmake_build(fmu, work)
    assert "libm.so" in _needed(lib), _needed(lib)
    run = _run_master(master, lib, fmu)
    assert run.returncode == 0, (run.returncode, run.stderr[-2000:])
    # the FMU's own binary under the same master: the same outputs
    shipped = work / "shipped" / lib.name
    shipped.parent.mkdir()
    with zipfile.ZipFile(fmu) as z:
        names = [n for n in z.namelist() if n.endswith(f"/{lib.name}") and ("linux64" in n or PLATFORM in n)]
        shipped.write_bytes(z.read(names[0]))
    ref = _run_master(master, shipped, fmu)
    assert ref.returncode == 0, ref.stderr[-2000:]
    got, want = ([float(x) for x in r.stdout.split()] for r in (run, ref))
    assert len(got) == len(want) > 0
    assert all(abs(a - b) <= 1e-12 * (1 + abs(b)) for a, b in zip(got, want)), list(zip(got, want))


@pytest.fixture(scope="module")
def planar_and_flex(fmus) -> dict:
    from rnsfmu.fmu.builder import build_fmu
    from rnsfmu.fmu.flex_models import flex_specs
    out = dict(fmus)
    out.update({s.model_identifier: build_fmu(s, FMU_DIR, platforms=["linux64"]) for s in flex_specs()})
    return out


@pytest.fixture(scope="module")
def fmi3_arrays() -> dict:
    """The planar FMI 3.0 FMUs (as tests/test_fmi3.py builds them)."""
    from rnsfmu.fmu.models import build_all
    return dict(build_all(FMU3_DIR, fmi_version=3))


# the FMI 3.0 FMUs built through CMake (slow): the plant (states, substeps) and RNS-C (the largest C), arrays and
# scalars; one generator writes every buildDescription.xml, the other two FMUs' are only read (the test above)
FMI3_CMAKE = ("rnsfmu_plant", "rnsfmu_rns_controller")


@pytest.fixture(scope="module")
def fmi3_fmus(fmi3_arrays) -> dict:
    """... and the scalar variants of FMI3_CMAKE (the ones tests/test_fmi3_scalar.py builds too: shared)."""
    from rnsfmu.fmu.builder import SCALAR_SUFFIX, build_fmu
    from rnsfmu.fmu.models import all_specs
    specs = [s for s in all_specs() if s.model_identifier in FMI3_CMAKE]
    return {**{k: fmi3_arrays[k] for k in FMI3_CMAKE},
            **{s.model_identifier + SCALAR_SUFFIX: build_fmu(s, FMU3_DIR, fmi_version=3, scalar=True)
               for s in specs}}


def _scalar_trajectory() -> Path:
    from rnsfmu.fmu.builder import build_fmu
    from rnsfmu.fmu.models import trajectory_spec
    return build_fmu(trajectory_spec(), FMU3_DIR, fmi_version=3, scalar=True)


@pytest.mark.slow
def test_description_declares_the_math_library(planar_and_flex, fmi3_arrays):
    """Every FMU's buildDescription.xml has the math library as a Library of its one BuildConfiguration, valid
    against fmpy's copy of fmi3BuildDescription.xsd."""
    from fmpy.model_description import read_build_description
    for fmu in list(planar_and_flex.values()) + list(fmi3_arrays.values()) + [_scalar_trajectory()]:
        read_build_description(str(fmu), validate=True)
        with zipfile.ZipFile(fmu) as z:
            root = ET.fromstring(z.read("sources/buildDescription.xml"))
        (bc,) = root.findall("BuildConfiguration")
        libs = [(lib.get("name"), lib.get("external")) for lib in bc.findall("Library")]
        assert libs == [("m", "true")], (fmu.name, libs)


@pytest.mark.slow
def test_trajectory_builds_from_the_description(fmus, fmi3_arrays, master, tmp_path):
    """The quick one (seconds): the trajectory FMU, FMI 2.0 and both FMI 3.0 variants."""
    for key, fmu in (("fmi2", fmus["rnsfmu_trajectory"]), ("fmi3", fmi3_arrays["rnsfmu_trajectory"]),
                     ("fmi3s", _scalar_trajectory())):
        _check(fmu, tmp_path / key, master)


@pytest.mark.slow
def test_fmi2_fmus_build_from_the_description(planar_and_flex, master, tmp_path):
    """Every planar and flexible-base FMI 2.0 FMU (minutes: the controllers' C is large)."""
    for mid, fmu in planar_and_flex.items():
        _check(fmu, tmp_path / mid, master)


@pytest.mark.slow
def test_fmi3_fmus_build_from_the_description(fmi3_fmus, master, tmp_path):
    """The planar FMI 3.0 plant and RNS-C, arrays and scalars (a minute)."""
    for mid, fmu in fmi3_fmus.items():
        _check(fmu, tmp_path / mid, master)


def test_without_the_library_it_does_not_load(fmus, master, tmp_path):
    """The control: the description without its Library gives a library with no NEEDED libm, which the master
    cannot load (the defect of the description before the Library)."""
    fmu = fmus["rnsfmu_trajectory"]
    lib = cmake_build(fmu, tmp_path, libraries=False)
    assert "libm.so" not in _needed(lib)
    run = _run_master(master, lib, fmu)
    assert run.returncode == 10 and "undefined symbol" in run.stderr, (run.returncode, run.stderr)


@pytest.mark.slow
def test_spatial_fmus_in_the_cache_build_from_the_description(master, tmp_path):
    """The spatial arms' FMUs already built in build/fmus (none is built here)."""
    from rnsfmu.fmu.spatial_models import identifiers
    fmus = [FMU_DIR / f"{mid}.fmu" for mid in identifiers("panda").values()]
    fmus = [f for f in fmus if f.is_file()]
    if not fmus:
        pytest.skip("no spatial FMU in build/fmus (rnsfmu build --arm panda)")
    for fmu in fmus:
        _check(fmu, tmp_path / fmu.stem, master)
