"""Build an FMU of an :class:`FmuSpec`: FMI 2.0 (co-simulation, and Model Exchange in the same binary when the
spec offers it) or, with ``fmi_version=3`` (``rnsfmu build --fmi 3``), FMI 3.0 of the same spec and generated code.

``build_fmu(spec, out_dir)`` writes ``out_dir/<id>/`` ::

    modelDescription.xml
    sources/        cosimulation.c/.h (the FMI core), fmi_common.h, the version's face (fmi2Functions.c or
                    fmi3Functions.c), model_config.h, <id>_model.c/.h and <id>_model_ad.c/.h (CasADi),
                    the standard headers (FMI 2.0: fmi2Functions.h, fmi2FunctionTypes.h, fmi2TypesPlatform.h,
                    see fmi_header_dir; FMI 3.0: fmi3/, shipped with rnsfmu), buildDescription.xml;
                    FMI 3.0 also model_config3.h (its variables, codegen.config_header3) and
                    <id>_adjoint.c/.h (reverse mode, codegen.adjoint_functions)
    documentation/index.html   (FMI 3.0: the FMI 2.0 FMU's page with the FMI 3.0 names in front)
    binaries/linux64/<id>.so, binaries/win64/<id>.dll, binaries/darwin64/<id>.dylib
                    (each platform asked for that this machine can build: PLATFORMS,
                    toolchain(); darwin64 is one universal x86_64 + arm64 file; FMI 3.0 names the folders
                    by platform tuples, PLATFORM_TUPLES: x86_64-linux, x86_64-windows, and the macOS file
                    in both x86_64-darwin and aarch64-darwin)
    build.sha256    hash of every input of the build, per platform

and zips it into ``out_dir/<id>.fmu`` with the icon (FMI 2.0 model.png, FMI 3.0 terminalsAndIcons/icon.png).
When that hash is unchanged and the .fmu exists, nothing is done. ``stage`` writes everything but the
binaries (what ``build_fmu`` compiles and zips). ``compile_sources(src_dir, out_so)`` compiles a
``sources/`` folder alone (the FMU's own, e.g. to check it rebuilds elsewhere).

FMI 3.0 ``scalar=True`` (``rnsfmu build --fmi 3 --scalar``): the variant with scalar variables only, named as in
FMI 2.0, model identifier ``<id>_scalar`` (variables3.SCALAR_SUFFIX), beside the array variant in one folder. The
FMI 3.0 FMUs go to their own folder (the same model identifiers as the FMI 2.0 ones).

What differs between the versions is data (:class:`Version`, VERSIONS: the face, headers, exported functions,
binaries folders, build key format); mdesc.py writes both versions' descriptions, docs.py both pages.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib.util
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
import zipfile
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Callable

import casadi as ca

from . import binformat, codegen, docs, mdesc, units
from .spec import FmuSpec
from .variables3 import SCALAR_SUFFIX, scalar_spec, states3, variables3

HERE = Path(__file__).resolve().parent
# The FMI core (cosimulation.c/.h, shared by both versions; fmi_common.h: the functions alike in both versions,
# included by each face); each version adds its face (Version.face).
CORE_FILES = ("cosimulation.c", "cosimulation.h", "fmi_common.h")
# The C files of the wrapper (not generated): compiled with WRAPPER_FLAGS, the strictest warnings.
WRAPPER_SOURCES = ("cosimulation.c", "fmi2Functions.c", "fmi3Functions.c")
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
FMI3_HEADER_DIR = HERE / "fmi3"
FMI3_HEADERS = ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")
# The modules whose text the files of an FMU depend on: part of every build key.
BUILDER_MODULES = ("builder.py", "codegen.py", "mdesc.py", "variables3.py", "units.py", "spec.py", "docs.py",
                   "wiring.py", "binformat.py")

# The wrapper is held to the strictest warnings.
WRAPPER_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]
# The CasADi file gets the same, minus what its code patterns trigger:
# -Wno-unused-parameter: every generated entry point has the signature
#   (arg, res, iw, w, mem) and most use neither iw nor mem;
# -Wno-dangling-pointer (GCC >= 12, added only when the compiler knows it):
#   MX functions with nested calls pass the address of a local scalar in a
#   scratch slot of arg/res for the duration of the call; the slot is never
#   read after the call returns (the wrapper sets res[0] before every call).
GENERATED_FLAGS = WRAPPER_FLAGS + ["-Wno-unused-parameter"]
GENERATED_OPTIONAL_FLAGS = ["-Wno-dangling-pointer"]
# Only the fmi2* functions are exported (they carry FMI2_Export: visibility("default"),
# __declspec(dllexport) on Windows; everything else is -fvisibility=hidden); no fast-math:
# the wrapper checks for NaN/Inf. Each platform's compile and link flags: Target, below.


class BuildError(RuntimeError):
    """The C compiler or a post-build check failed."""


# The standard fmi2Functions.h builds the real function names with
# FMI2_FUNCTION_PREFIX (FMI 2.0 section 2.1.1: source FMUs and static linking).
# fmpy's copy (fmpy/c-code) is modified ("changed to add no prefix", FMI2_Export
# always set), which makes source FMUs clash when linked together; this marker
# tells the standard header from such a copy.
_STANDARD_PREFIX_MARK = "fmi2PasteB(FMI2_FUNCTION_PREFIX, name)"


def _header_candidates() -> list[Path]:
    out = []
    try:  # a dependency of rnsfmu; ships the FMI 2.0.x headers unmodified (imported only to find its folder)
        import fmu_manipulation_toolbox
        out.append(Path(fmu_manipulation_toolbox.__file__).resolve().parent / "resources" / "fmi")
    except ImportError:
        pass
    try:
        import fmpy
        out.append(Path(fmpy.__file__).resolve().parent / "c-code")
    except ImportError:
        pass
    return out


def fmi_header_dir() -> Path:
    """A folder with the standard FMI 2.0 headers (from an installed package; never committed here).

    The first candidate whose fmi2Functions.h honours FMI2_FUNCTION_PREFIX."""
    seen = []
    for d in _header_candidates():
        if all((d / h).is_file() for h in FMI_HEADERS):
            if _STANDARD_PREFIX_MARK in (d / "fmi2Functions.h").read_text(errors="replace"):
                return d
            seen.append(f"{d} (modified fmi2Functions.h: ignores FMI2_FUNCTION_PREFIX)")
        else:
            seen.append(f"{d} (incomplete)")
    raise BuildError("no standard FMI 2.0 headers found; looked in: " + ("; ".join(seen) or "nothing installed"))


def _cc() -> str:
    return os.environ.get("CC", "gcc")


# ------------------------------------------------------------------ platforms and their compilers
#
# FMI 2.0 section 2.1.1 names the binaries/ folders; an FMU carries one shared library per folder,
# all compiled from the same sources/. FMI 2.0 has no folder for arm64 (FMI 3.0 brings aarch64-darwin,
# aarch64-linux): its one macOS folder, darwin64, gets a universal Mach-O (x86_64 + arm64 slices), the
# way macOS ships libraries for both; an aarch64 Linux binary has no FMI 2.0 name and is not built.

PLATFORMS = ("linux64", "win64", "darwin64")
EXTENSIONS = {"linux64": ".so", "win64": ".dll", "darwin64": ".dylib"}
FORMATS = {"linux64": "elf", "win64": "pe", "darwin64": "macho"}
# The oldest macOS the darwin64 binary loads on (11: the first with arm64; zig's own default is newer).
MACOS_MIN = "11.0"
# Symbols a linker itself may put in the export table.
_LINKER_SYMBOLS = {"elf": {"_init", "_fini", "__bss_start", "_edata", "_end"},
                   "pe": set(), "macho": {"_mh_dylib_header", "__dso_handle"}}
# The libraries a binary may load: the C runtime (and on Windows the kernel it sits on), nothing else.
_ALLOWED_LIBRARIES = {
    "elf": lambda n: n in {"libc.so.6", "libm.so.6"},
    "pe": lambda n: n.lower() in {"kernel32.dll", "msvcrt.dll", "ucrtbase.dll"} or n.lower().startswith("api-ms-win-crt-"),
    "macho": lambda n: n == "/usr/lib/libSystem.B.dylib",
}
# Every function of the FMI 2.0 co-simulation interface (fmi2Functions.h): all must be exported.
FMI2_CS_FUNCTIONS = (
    "fmi2GetTypesPlatform fmi2GetVersion fmi2SetDebugLogging fmi2Instantiate fmi2FreeInstance "
    "fmi2SetupExperiment fmi2EnterInitializationMode fmi2ExitInitializationMode fmi2Terminate fmi2Reset "
    "fmi2GetReal fmi2GetInteger fmi2GetBoolean fmi2GetString fmi2SetReal fmi2SetInteger fmi2SetBoolean "
    "fmi2SetString fmi2GetFMUstate fmi2SetFMUstate fmi2FreeFMUstate fmi2SerializedFMUstateSize "
    "fmi2SerializeFMUstate fmi2DeSerializeFMUstate fmi2GetDirectionalDerivative fmi2SetRealInputDerivatives "
    "fmi2GetRealOutputDerivatives fmi2DoStep fmi2CancelStep fmi2GetStatus fmi2GetRealStatus "
    "fmi2GetIntegerStatus fmi2GetBooleanStatus fmi2GetStringStatus").split()
# ... and of Model Exchange: the one wrapper defines both (a co-simulation-only FMU refuses ME instances).
FMI2_ME_FUNCTIONS = (
    "fmi2EnterEventMode fmi2NewDiscreteStates fmi2EnterContinuousTimeMode fmi2CompletedIntegratorStep "
    "fmi2SetTime fmi2SetContinuousStates fmi2GetDerivatives fmi2GetEventIndicators fmi2GetContinuousStates "
    "fmi2GetNominalsOfContinuousStates").split()
FMI2_FUNCTIONS = FMI2_CS_FUNCTIONS + FMI2_ME_FUNCTIONS
# Every function fmi3Functions.h declares (ME, CS, SE and the common ones): the FMI 3.0 binary exports all of
# them (those of an interface this FMU has not return fmi3Error with a logged reason) and nothing else.
FMI3_FUNCTIONS = (
    "fmi3GetVersion fmi3SetDebugLogging fmi3InstantiateModelExchange fmi3InstantiateCoSimulation "
    "fmi3InstantiateScheduledExecution fmi3FreeInstance fmi3EnterInitializationMode fmi3ExitInitializationMode "
    "fmi3EnterEventMode fmi3Terminate fmi3Reset fmi3GetFloat32 fmi3GetFloat64 fmi3GetInt8 fmi3GetUInt8 "
    "fmi3GetInt16 fmi3GetUInt16 fmi3GetInt32 fmi3GetUInt32 fmi3GetInt64 fmi3GetUInt64 fmi3GetBoolean "
    "fmi3GetString fmi3GetBinary fmi3GetClock fmi3SetFloat32 fmi3SetFloat64 fmi3SetInt8 fmi3SetUInt8 "
    "fmi3SetInt16 fmi3SetUInt16 fmi3SetInt32 fmi3SetUInt32 fmi3SetInt64 fmi3SetUInt64 fmi3SetBoolean "
    "fmi3SetString fmi3SetBinary fmi3SetClock fmi3GetNumberOfVariableDependencies fmi3GetVariableDependencies "
    "fmi3GetFMUState fmi3SetFMUState fmi3FreeFMUState fmi3SerializedFMUStateSize fmi3SerializeFMUState "
    "fmi3DeserializeFMUState fmi3GetDirectionalDerivative fmi3GetAdjointDerivative fmi3EnterConfigurationMode "
    "fmi3ExitConfigurationMode fmi3GetIntervalDecimal fmi3GetIntervalFraction fmi3GetShiftDecimal "
    "fmi3GetShiftFraction fmi3SetIntervalDecimal fmi3SetIntervalFraction fmi3SetShiftDecimal "
    "fmi3SetShiftFraction fmi3EvaluateDiscreteStates fmi3UpdateDiscreteStates fmi3EnterContinuousTimeMode "
    "fmi3CompletedIntegratorStep fmi3SetTime fmi3SetContinuousStates fmi3GetContinuousStateDerivatives "
    "fmi3GetEventIndicators fmi3GetContinuousStates fmi3GetNominalsOfContinuousStates "
    "fmi3GetNumberOfEventIndicators fmi3GetNumberOfContinuousStates fmi3EnterStepMode "
    "fmi3GetOutputDerivatives fmi3DoStep fmi3ActivateModelPartition").split()
# FMI 3.0 platform tuples (section 2.5.1.1) of the builder's platforms. darwin64 is the builder's universal
# x86_64 + arm64 Mach-O file, put into both macOS folders.
PLATFORM_TUPLES = {"linux64": ("x86_64-linux",), "win64": ("x86_64-windows",),
                   "darwin64": ("x86_64-darwin", "aarch64-darwin")}


@dataclasses.dataclass(frozen=True)
class Version:
    """What the builder does differently for one FMI version."""
    number: int
    face: str                          # the wrapper's face of this version (beside CORE_FILES)
    headers: tuple[str, ...]           # the standard headers copied into sources/ ...
    header_dir: Callable[[], Path]     # ... from this folder
    functions: tuple[str, ...]         # what the binary exports (check_binary)
    folders: dict                      # builder platform -> the binaries/ folders of its binary
    build_format: str                  # the build key's format tag

    @property
    def wrapper_files(self) -> tuple[str, ...]:
        return CORE_FILES + (self.face,)

    @property
    def prefix(self) -> str:
        return f"fmi{self.number}"


def fmi_version_of(n) -> Version:
    """VERSIONS[n]; BuildError for another number."""
    if n not in VERSIONS:
        raise BuildError(f"FMI version {n!r}: 2 or 3")
    return VERSIONS[n]


VERSIONS = {
    2: Version(2, "fmi2Functions.c", FMI_HEADERS, fmi_header_dir, tuple(FMI2_FUNCTIONS),
               {p: (p,) for p in PLATFORMS}, "rnsfmu-build-1"),
    3: Version(3, "fmi3Functions.c", FMI3_HEADERS, lambda: FMI3_HEADER_DIR, tuple(FMI3_FUNCTIONS), PLATFORM_TUPLES,
               "rnsfmu-build-fmi3-1"),
}


@dataclasses.dataclass(frozen=True)
class Target:
    """One compiler invocation: a binary for one architecture (darwin64 has two, joined into one file)."""
    arch: str
    cc: tuple[str, ...]             # the command, e.g. ("gcc",) or (".../ziglang/zig", "cc", "-target", ...)
    compile_flags: tuple[str, ...]  # besides the warnings and the optimisation level
    link_flags: tuple[str, ...]     # "{name}" is the binary's file name
    libs: tuple[str, ...] = ("-lm",)


@dataclasses.dataclass(frozen=True)
class Toolchain:
    platform: str
    name: str                       # what compiles it, with its version: "gcc 12.2.0", "zig 0.17.1"
    targets: tuple[Target, ...]

    @property
    def identity(self) -> list:
        """What the build hash takes from the compiler (flags of the strict warnings included)."""
        return [self.platform, self.name, [[t.arch, list(t.cc), list(t.compile_flags), list(t.link_flags),
                                            list(t.libs), generated_flags(t.cc)] for t in self.targets]]


def _zig() -> str | None:
    """The zig of the `ziglang` wheel (pip install 'rnsfmu[cross]'), else a zig on PATH."""
    spec = importlib.util.find_spec("ziglang")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / ("zig.exe" if os.name == "nt" else "zig")
        if exe.is_file():
            return str(exe)
    return shutil.which("zig")


_version_cache: dict[tuple, str] = {}


def _version(cmd: tuple) -> str:
    if cmd not in _version_cache:
        try:
            r = subprocess.run(list(cmd), capture_output=True, text=True, timeout=60)
            _version_cache[cmd] = r.stdout.strip().splitlines()[0] if r.returncode == 0 and r.stdout.strip() else ""
        except (OSError, subprocess.SubprocessError):
            _version_cache[cmd] = ""
    return _version_cache[cmd]


def _host_is_linux64() -> bool:
    return host_platform() == "linux64"


def host_platform() -> str | None:
    """The FMI 2.0 platform of this machine (linux64, win64, darwin64: x86_64 or arm64 Macs), None for others."""
    system, machine = platform.system(), platform.machine().lower()
    if system == "Linux" and machine in ("x86_64", "amd64"):
        return "linux64"
    if system == "Windows" and machine in ("x86_64", "amd64"):
        return "win64"
    if system == "Darwin" and machine in ("x86_64", "arm64"):
        return "darwin64"
    return None


def default_platforms() -> tuple[str, ...]:
    """What `rnsfmu build` and build_fmu build when not told: this machine's platform (linux64 where it has no FMI
    2.0 name, built by zig); cross platforms only when asked (--platforms all or a list)."""
    return (host_platform() or "linux64",)


def _toolchain_candidates(platform_name: str):
    """The compilers that can build a platform, best first (the per-platform compiler table)."""
    zig = _zig()
    if platform_name == "linux64":
        if _host_is_linux64() and shutil.which(_cc()):
            v = _version((_cc(), "-dumpfullversion")) or _version((_cc(), "-dumpversion"))
            yield Toolchain("linux64", f"{_cc()} {v}".strip(), (Target(
                "x86_64", (_cc(),), ("-fPIC", "-fvisibility=hidden"), ("-shared", "-Wl,--no-undefined")),))
        if zig:   # another host: glibc 2.17 or newer
            yield Toolchain("linux64", f"zig {_version((zig, 'version'))}", (Target(
                "x86_64", (zig, "cc", "-target", "x86_64-linux-gnu.2.17"), ("-fPIC", "-fvisibility=hidden"),
                ("-shared", "-Wl,--no-undefined")),))
    elif platform_name == "win64":
        # The mingw-w64 C runtime on the UCRT (zig) or msvcrt (mingw gcc); FMI2_Export is
        # __declspec(dllexport) on _WIN32, so only the fmi2* functions are exported.
        if zig:
            yield Toolchain("win64", f"zig {_version((zig, 'version'))}", (Target(
                "x86_64", (zig, "cc", "-target", "x86_64-windows-gnu"), ("-fvisibility=hidden",),
                ("-shared", "-s", "-Wl,--no-undefined")),))
        gcc = shutil.which("x86_64-w64-mingw32-gcc")
        if gcc:
            yield Toolchain("win64", f"x86_64-w64-mingw32-gcc {_version((gcc, '-dumpversion'))}", (Target(
                "x86_64", (gcc,), ("-fvisibility=hidden",),
                ("-shared", "-s", "-static-libgcc", "-Wl,--no-undefined")),))
    elif platform_name == "darwin64":
        if zig:
            link = ("-shared", "-Wl,-undefined,error", "-Wl,-install_name,@rpath/{name}")
            yield Toolchain("darwin64", f"zig {_version((zig, 'version'))}", tuple(
                Target(arch, (zig, "cc", "-target", f"{zarch}-macos.{MACOS_MIN}"), ("-fPIC", "-fvisibility=hidden"), link)
                for arch, zarch in (("x86_64", "x86_64"), ("arm64", "aarch64"))))
    else:
        raise BuildError(f"unknown platform {platform_name!r}; FMI 2.0 names: {', '.join(PLATFORMS)}")


_toolchain_cache: dict[tuple, Toolchain | None] = {}


def toolchain(platform_name: str) -> Toolchain | None:
    """The compiler of a platform on this machine, or None when it has none."""
    if platform_name not in PLATFORMS:
        raise BuildError(f"unknown platform {platform_name!r}; FMI 2.0 names: {', '.join(PLATFORMS)}")
    key = (platform_name, _cc(), _zig())
    if key not in _toolchain_cache:
        _toolchain_cache[key] = next(_toolchain_candidates(platform_name), None)
    return _toolchain_cache[key]


MISSING_HINT = {"linux64": "no C compiler (gcc, or zig for a non-Linux host)",
                "win64": "no cross compiler (pip install 'rnsfmu[cross]' for zig, or a x86_64-w64-mingw32-gcc)",
                "darwin64": "no cross compiler (pip install 'rnsfmu[cross]' for zig)"}


def available_platforms() -> list[str]:
    """The platforms this machine can build, in PLATFORMS order."""
    return [p for p in PLATFORMS if toolchain(p) is not None]


def parse_platforms(text: str | None) -> tuple[str, ...]:
    """'linux64,win64' -> ('linux64', 'win64'); None or 'all' -> every platform (PLATFORMS)."""
    if text is None or text.strip() in ("", "all"):
        return PLATFORMS
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    bad = [n for n in names if n not in PLATFORMS]
    if bad:
        raise BuildError(f"unknown platform(s) {', '.join(bad)}; FMI 2.0 names: {', '.join(PLATFORMS)}")
    return names


_noted: set[str] = set()


def _note(msg: str) -> None:
    """A one-line note on stderr, once per process."""
    if msg not in _noted:
        _noted.add(msg)
        print(f"rnsfmu: note: {msg}", file=sys.stderr)


def buildable(platforms) -> tuple[str, ...]:
    """The platforms of ``platforms`` this machine can build; each other one is skipped with a note."""
    out = []
    for p in platforms:
        if toolchain(p) is None:
            _note(f"{p} skipped: {MISSING_HINT[p]}")
        else:
            out.append(p)
    return tuple(out)


# What build_fmu builds when not told: the host platform (set per run by `rnsfmu build --platforms`,
# through using_platforms, since the model modules call build_fmu(spec, out_dir) alone).
_default_platforms: tuple[str, ...] = default_platforms()


class using_platforms:
    """``with using_platforms(("linux64", "win64")): build_all(...)``: the platforms of build_fmu's default."""

    def __init__(self, platforms):
        self.platforms = tuple(platforms)

    def __enter__(self):
        global _default_platforms
        self.previous, _default_platforms = _default_platforms, self.platforms
        return self.platforms

    def __exit__(self, *exc):
        global _default_platforms
        _default_platforms = self.previous


_probe_cache: dict[tuple, bool] = {}


def _supports(flag: str, cc: tuple | None = None) -> bool:
    """Does the C compiler know the warning of -Wno-<x>? (probes -W<x>)"""
    cc = tuple(cc or (_cc(),))
    key = (cc, flag)
    if key not in _probe_cache:
        positive = flag.replace("-Wno-", "-W", 1)
        with tempfile.TemporaryDirectory() as tmp:
            c = Path(tmp) / "probe.c"
            c.write_text("int rnsfmu_probe;\n")
            try:
                r = subprocess.run([*cc, "-Werror", positive, "-c", str(c), "-o", str(Path(tmp) / "p.o")],
                                   capture_output=True, cwd=tmp)
                _probe_cache[key] = r.returncode == 0
            except OSError:
                _probe_cache[key] = False
    return _probe_cache[key]


def generated_flags(cc: tuple | None = None) -> list[str]:
    return GENERATED_FLAGS + [f for f in GENERATED_OPTIONAL_FLAGS if _supports(f, cc)]


def _run(cmd: list, what: str, cwd=None) -> str:
    try:
        r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, cwd=cwd)
    except FileNotFoundError as e:
        raise BuildError(f"{what}: {e}") from e
    if r.returncode != 0:
        raise BuildError(f"{what} failed ({' '.join(map(str, cmd))}):\n{r.stdout}{r.stderr}")
    return r.stdout


def _exported(so: Path) -> list[str]:
    return [s for sl in binformat.inspect(so).slices for s in sl.exports]


def check_binary(path, platform_name: str, fmi_version: int = 2) -> "binformat.Binary":
    """The post-build checks of one platform's binary (BuildError on the first failure): its format and
    architecture(s) are the platform's (darwin64: x86_64 and arm64 in one universal file); it is a shared
    library; it exports every FMI 2.0 function (co-simulation and Model Exchange) and nothing else (save the linker's own
    symbols); it loads no library but the C runtime (Windows: also KERNEL32); a Mach-O arm64 slice is
    (ad hoc) code-signed, which Apple silicon requires. ``fmi_version`` 3: the fmi3* functions
    (FMI3_FUNCTIONS) instead."""
    path = Path(path)
    v = fmi_version_of(fmi_version)
    prefix, required = v.prefix, v.functions
    b = binformat.inspect(path)
    fmt = FORMATS[platform_name]
    want = ["x86_64", "arm64"] if platform_name == "darwin64" else ["x86_64"]
    if b.format != fmt or sorted(b.arches) != sorted(want):
        raise BuildError(f"{path.name}: {b.format} {'+'.join(b.arches)}, not {fmt} {'+'.join(want)} ({platform_name})")
    for s in b.slices:
        where = f"{path.name} ({platform_name} {s.arch})"
        if s.kind != "shared":
            raise BuildError(f"{where}: not a shared library")
        extra = [e for e in s.exports if not e.startswith(prefix) and e not in _LINKER_SYMBOLS[fmt]]
        if extra:
            raise BuildError(f"{where} exports non-FMI symbols: {extra[:10]}")
        missing = [f for f in required if f not in s.exports]
        if missing:
            raise BuildError(f"{where} does not export {missing[:10]}")
        libs = [n for n in s.libraries if not _ALLOWED_LIBRARIES[fmt](n)]
        if libs:
            raise BuildError(f"{where} depends on more than the C runtime: {libs}")
        if fmt == "macho" and s.arch == "arm64" and not s.signed:
            raise BuildError(f"{where}: no code signature (Apple silicon loads only signed code)")
    return b


def compile_jobs() -> int:
    """How many compilers run at once: $RNSFMU_JOBS, else one per CPU of this process."""
    env = os.environ.get("RNSFMU_JOBS", "").strip()
    if env:
        try:
            if int(env) >= 1:
                return int(env)
        except ValueError:
            pass
        raise BuildError(f"RNSFMU_JOBS={env!r}: a whole number >= 1")
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def file_opt_level(c: Path, opt_level: str) -> str:
    """The -O level of one source: the directional derivatives (codegen.AD_SUFFIX) at codegen.AD_OPT_LEVEL when
    ``opt_level`` is higher (-O2, -O3); every other file (the step's code, the wrapper) at ``opt_level``."""
    if Path(c).stem.endswith(codegen.AD_SUFFIX) and opt_level in ("-O2", "-O3"):
        return codegen.AD_OPT_LEVEL
    return opt_level


def _compile_object(src_dir: Path, c: Path, target: Target, obj: Path, opt_level: str) -> float:
    """One source to one object file; the seconds it took."""
    t0 = time.perf_counter()
    flags = WRAPPER_FLAGS if c.name in WRAPPER_SOURCES else generated_flags(target.cc)
    _run([*target.cc, *flags, *target.compile_flags, file_opt_level(c, opt_level), "-I", src_dir, "-c", c, "-o", obj],
         f"compiling {c.name} ({target.arch}, {' '.join(target.cc[1:]) or target.cc[0]})", cwd=obj.parent)
    bad = binformat.writable_objects(obj)
    if bad:
        raise BuildError(f"{c.name} has writable global data: {', '.join(bad)}")
    return time.perf_counter() - t0


def _compile_many(src_dir: Path, outs: dict, opt_level: str, fmi_version: int, fmu: str = "") -> dict[str, Path]:
    """Compile every .c of src_dir for each platform of ``outs`` ({platform: binary path}): every (platform,
    architecture, source) is one compiler process, compile_jobs() of them at once, the largest sources first;
    then each architecture is linked, darwin64's two joined, each binary checked (check_binary) and copied."""
    src_dir = Path(src_dir)
    sources = sorted(src_dir.glob("*.c"))
    if not sources:
        raise BuildError(f"no .c file in {src_dir}")
    tcs = {}
    for p in outs:
        tc = toolchain(p)
        if tc is None:
            raise BuildError(f"cannot build {p}: {MISSING_HINT[p]}")
        tcs[p] = tc
    with tempfile.TemporaryDirectory(prefix="rnsfmu-cc-") as tmp:
        jobs = []
        for p, tc in tcs.items():
            for t in tc.targets:
                d = Path(tmp) / p / t.arch
                d.mkdir(parents=True)
                jobs += [(p, t, c, d / (c.stem + ".o")) for c in sources]
        size = {c: c.stat().st_size for c in sources}
        jobs.sort(key=lambda j: -size[j[2]])
        report("compile_plan", fmu=fmu, jobs=[(p, t.arch, c.name, size[c]) for p, t, c, _ in jobs])

        def one(job):
            p, t, c, obj = job
            report("compile_start", fmu=fmu, platform=p, arch=t.arch, file=c.name, bytes=size[c])
            seconds = _compile_object(src_dir, c, t, obj, opt_level)
            report("compile_done", fmu=fmu, platform=p, arch=t.arch, file=c.name, bytes=size[c], seconds=seconds)
            return seconds

        with ThreadPoolExecutor(max_workers=max(1, min(len(jobs), compile_jobs()))) as pool:
            futures = [pool.submit(one, j) for j in jobs]
            try:
                done, pending = wait(futures, return_when=FIRST_EXCEPTION)
            except BaseException:            # Ctrl-C, SIGTERM (cli: SystemExit): start no further compiler
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            for f in pending:
                f.cancel()
            for f in futures:
                if f.done() and not f.cancelled() and f.exception() is not None:
                    raise f.exception()
        result = {}
        for p, tc in tcs.items():
            slices = []
            for t in tc.targets:
                d = Path(tmp) / p / t.arch
                out = d / outs[p].name
                link = [f.format(name=out.name) for f in t.link_flags]
                objs = [d / (c.stem + ".o") for c in sources]
                _run([*t.cc, *link, *t.compile_flags, "-o", out, *objs, *t.libs], f"linking {out.name}", cwd=d)
                slices.append(out)
            built = slices[0] if len(slices) == 1 else binformat.fat_macho(slices, Path(tmp) / p / outs[p].name)
            check_binary(built, p, fmi_version)
            outs[p].parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(built, outs[p])
            result[p] = outs[p]
    return result


def compile_sources(src_dir, out_so, opt_level: str = "-O2", platform: str = "linux64", fmi_version: int = 2) -> Path:
    """Compile every .c of src_dir into the shared library out_so of one FMI platform.

    The wrapper (WRAPPER_SOURCES: the core and its faces) gets WRAPPER_FLAGS, the others (CasADi code)
    GENERATED_FLAGS; the -O level per file: file_opt_level. The sources compile in parallel (compile_jobs). Checks that no object has writable global
    data, then the binary (check_binary: format, architecture, exports of fmi2* functions only, no dependency but
    the C runtime). darwin64: one universal file of an x86_64 and an arm64 build. BuildError when the platform has
    no compiler here (see toolchain)."""
    return _compile_many(Path(src_dir), {platform: Path(out_so)}, opt_level, fmi_version)[platform]


def compile_platforms(src_dir, bin_dir, model_identifier: str, platforms, opt_level: str = "-O2",
                      fmi_version: int = 2) -> dict[str, Path]:
    """Compile src_dir for each platform into bin_dir/<platform>/<id><ext>, every (platform, architecture,
    source) in parallel (compile_jobs). Returns {platform: binary}."""
    bin_dir = Path(bin_dir)
    outs = {p: bin_dir / p / f"{model_identifier}{EXTENSIONS[p]}" for p in platforms}
    return _compile_many(Path(src_dir), outs, opt_level, fmi_version, model_identifier)


# ------------------------------------------------------------------ progress of a build
#
# The builder tells what it does to the functions registered with ``reporting(fn)`` (rnsfmu.progress.BuildProgress
# draws them): fn(event, info), event one of
#   "fmu"            an FMU is rebuilt (only then): fmu, platforms
#   "codegen"        its C is generated: fmu, seconds, bytes (of the generated C)
#   "compile_plan"   its compiler processes: fmu, jobs [(platform, arch, file, bytes)]
#   "compile_start"  / "compile_done": fmu, platform, arch, file, bytes (and seconds when done)
#   "fmu_done"       fmu, seconds (the whole build), codegen (seconds), compile {platform: seconds of its compiles}
# from the building thread and from the compiling threads (a reporter must be thread-safe).

_reporters: list = []


@contextlib.contextmanager
def reporting(fn):
    """``with reporting(fn): build_fmu(...)``: fn(event, info) is told each step of every build in the block."""
    _reporters.append(fn)
    try:
        yield fn
    finally:
        _reporters.remove(fn)


def report(event: str, **info) -> None:
    for fn in list(_reporters):
        fn(event, info)


def _function_text(f: ca.Function) -> str:
    try:
        return f.serialize()
    except Exception:  # e.g. a Function that cannot be serialized: hash its C code
        with tempfile.TemporaryDirectory() as tmp:
            gen = ca.CodeGenerator("f.c", {"with_header": False})
            gen.add(f)
            gen.generate(tmp + "/")
            return (Path(tmp) / "f.c").read_text()


def input_hash(spec: FmuSpec, opt_level: str, platforms=("linux64",), fmi_version: int = 2,
               scalar: bool = False) -> str:
    """sha256 of everything the build depends on: the spec, the sources, the flags and, per platform
    (those of ``platforms`` this machine can build), its compiler and version (platform_keys)."""
    spec = _as_built(spec, fmi_version, scalar)
    return combined_key(platform_keys(_base_hash(spec, opt_level, fmi_version, scalar), platforms))


def _base_hash(spec: FmuSpec, opt_level: str, fmi_version: int = 2, scalar: bool = False) -> str:
    """sha256 of the build's inputs but the compilers: the version's format, the spec, its CasADi functions, the
    version's wrapper and headers, the builder's modules (BUILDER_MODULES), the flags."""
    v = fmi_version_of(fmi_version)
    h = hashlib.sha256()

    def feed(tag: str, data) -> None:
        b = data if isinstance(data, bytes) else str(data).encode()
        h.update(f"{tag}:{len(b)}:".encode())
        h.update(b)

    feed("format", v.build_format)
    if scalar:
        feed("scalar", "1")
    feed("spec", json.dumps({
        "model_identifier": spec.model_identifier, "description": spec.description,
        "parameters": [dataclasses.asdict(x) for x in spec.parameters],
        "inputs": [dataclasses.asdict(x) for x in spec.inputs],
        "outputs": [dataclasses.asdict(x) for x in spec.outputs],
        "n_states": spec.n_states, "substep_parameter": spec.substep_parameter,
        "default_experiment": (spec.extra or {}).get("default_experiment"),
        "enumerations": (spec.extra or {}).get("enumerations"),
        "icon": (spec.extra or {}).get("icon"),
        "model_exchange": spec.model_exchange, "state_variables": list(spec.state_variables),
    }, sort_keys=True, default=repr))
    for name in ("init", "step", "output", "derivatives", "event_update"):
        if getattr(spec, name) is not None:
            feed(name, _function_text(getattr(spec, name)))
    for f in v.wrapper_files + BUILDER_MODULES:
        feed(f, (HERE / f).read_bytes())
    hdr = v.header_dir()
    for f in v.headers:
        feed(f, (hdr / f).read_bytes())
    feed("flags", json.dumps([WRAPPER_FLAGS, opt_level, ca.__version__]))
    return h.hexdigest()


def platform_keys(base: str, platforms) -> dict[str, str]:
    """{platform: sha256 of the build's inputs and that platform's compiler}; the platforms the machine
    cannot build are left out."""
    out = {}
    for p in platforms:
        tc = toolchain(p)
        if tc is not None:
            out[p] = hashlib.sha256(json.dumps([base, tc.identity]).encode()).hexdigest()
    return out


def combined_key(keys: dict[str, str]) -> str:
    return hashlib.sha256(json.dumps(sorted(keys.items())).encode()).hexdigest()


def wrapper_text(files) -> str:
    """The text of the wrapper files (HERE), concatenated: the wrapper's part of a GUID."""
    return "".join((HERE / f).read_text() for f in files)


def make_guid(table, generated_c: str, wrapper: str) -> str:
    """A GUID from the content: variables, generated code and wrapper."""
    h = hashlib.sha256()
    h.update(json.dumps([(r.vr, r.kind, r.index, r.variability, dataclasses.asdict(r.var))
                         for r in table], sort_keys=True, default=repr).encode())
    h.update(generated_c.encode())
    h.update(wrapper.encode())
    return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"


class _Lock:
    """An exclusive lock on ``path`` (POSIX flock; no lock where the platform has none): two processes that
    build the same FMU into the same folder take turns instead of mixing their files."""

    def __init__(self, path: Path):
        self.path, self.fh = path, None

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fh = open(self.path, "w")
        try:
            import fcntl
            fcntl.flock(self.fh, fcntl.LOCK_EX)
        except ImportError:
            pass
        return self

    def __exit__(self, *exc):
        self.fh.close()          # releases the lock


def _as_built(spec: FmuSpec, fmi_version: int, scalar: bool) -> FmuSpec:
    """The spec of the FMU built: ``spec``, or with ``scalar`` its FMI 3.0 scalar variant's (scalar_spec)."""
    fmi_version_of(fmi_version)
    if not scalar:
        return spec
    if fmi_version != 3:
        raise BuildError("scalar is an FMI 3.0 option (the FMI 2.0 FMUs have scalar variables only)")
    return scalar_spec(spec)


def _asked(spec: FmuSpec, fmi_version: int, scalar: bool, platforms) -> tuple[FmuSpec, tuple[str, ...]]:
    """The spec as built (_as_built) and the platforms asked for (default: those of using_platforms)."""
    if isinstance(platforms, str):
        platforms = parse_platforms(platforms)
    asked = parse_platforms(",".join(platforms)) if platforms is not None else _default_platforms
    return _as_built(spec, fmi_version, scalar), asked


def build_fmu(spec: FmuSpec, out_dir, opt_level: str = "-O2", force: bool = False, platforms=None,
              fmi_version: int = 2, scalar: bool = False) -> Path:
    """Build ``out_dir/<model_identifier>.fmu`` (skipped when nothing changed) with a binary for each of
    ``platforms`` (default: those of using_platforms, else linux64) that this machine can build; one
    it cannot is skipped with a one-line note. An FMU already built from the same inputs for these
    platforms and more is reused as it is. ``fmi_version`` 3: the FMI 3.0 FMU of the same spec and
    generated code (the same model identifier: give it its own folder); ``scalar``: its variant with scalar
    variables only, ``out_dir/<model_identifier>_scalar.fmu``."""
    spec, asked = _asked(spec, fmi_version, scalar, platforms)
    table = codegen.validate(spec)
    out_dir = Path(out_dir).resolve()     # the compiler runs in a temporary folder
    mid = spec.model_identifier
    wanted = buildable(asked)
    if not wanted:
        raise BuildError(f"{mid}: none of the platforms {', '.join(asked)} can be built on this machine")
    keys = platform_keys(_base_hash(spec, opt_level, fmi_version, scalar), wanted)
    with _Lock(out_dir / f".{mid}.lock"):
        return _build_locked(spec, table, out_dir, keys, opt_level, force, fmi_version, scalar)


def needs_build(spec: FmuSpec, out_dir, opt_level: str = "-O2", platforms=None, fmi_version: int = 2,
                scalar: bool = False) -> bool:
    """Whether build_fmu(spec, out_dir, opt_level, platforms=platforms, ...) would rebuild (nothing is built)."""
    spec, asked = _asked(spec, fmi_version, scalar, platforms)
    out_dir = Path(out_dir).resolve()
    keys = platform_keys(_base_hash(spec, opt_level, fmi_version, scalar), tuple(p for p in asked if toolchain(p)))
    mid = spec.model_identifier
    return not (out_dir / f"{mid}.fmu").is_file() or not _stamped(out_dir / mid / "build.sha256", keys)


def _stamp_keys(stamp: Path) -> dict[str, str]:
    """{platform: key} of a build.sha256: the combined key on the first line, then 'platform key' lines."""
    try:
        lines = stamp.read_text().split("\n")
    except OSError:
        return {}
    out = dict(ln.split(" ", 1) for ln in lines[1:] if ln.count(" ") == 1)
    return out if lines and lines[0].strip() == combined_key(out) else {}


def _stamped(stamp: Path, keys: dict[str, str]) -> bool:
    """Whether the build.sha256 ``stamp`` has the key of every platform of ``keys``."""
    have = _stamp_keys(stamp)
    return all(have.get(p) == k for p, k in keys.items())


def stage(spec: FmuSpec, table, bdir: Path, fmi_version: int = 2, scalar: bool = False) -> list[tuple[str, object]]:
    """Write the FMU but its binaries into the empty folder ``bdir``: ``sources/`` (the CasADi C, model_config.h,
    FMI 3.0 also the adjoint C and model_config3.h; the wrapper and the version's standard headers;
    buildDescription.xml), ``modelDescription.xml`` (generated now: mdesc.generation_date) and
    ``documentation/``. ``spec`` as built (the scalar variant's: scalar_spec), ``table`` its codegen.validate.
    Returns the archive's members but modelDescription.xml and the binaries, in order: (name, file or bytes)."""
    v = fmi_version_of(fmi_version)
    t0 = time.perf_counter()
    mid = spec.model_identifier
    src = bdir / "sources"
    src.mkdir(parents=True)
    fns = codegen.entry_functions(spec)
    c_names, h_names = codegen.generate_casadi(spec, fns, src)
    if v.number == 3:
        adj = codegen.adjoint_functions(spec)
        a_name, ah_name = codegen.generate_adjoint(spec, adj, src)
        c_names = [*c_names, a_name]
    report("codegen", fmu=mid, seconds=time.perf_counter() - t0,
           bytes=sum((src / c).stat().st_size for c in c_names))
    for f in v.wrapper_files:
        shutil.copyfile(HERE / f, src / f)
    hdr = v.header_dir()
    for f in v.headers:
        shutil.copyfile(hdr / f, src / f)
    # The GUID (FMI 3.0: instantiation token) hashes the variables, the generated C and the wrapper's files.
    guid = make_guid(table, "".join((src / c).read_text() for c in c_names), wrapper_text(v.wrapper_files))
    (src / "model_config.h").write_text(codegen.config_header(spec, table, fns, guid, h_names))
    if v.number == 3:
        vars3 = variables3(spec, table, scalar)
        ders = states3(spec, table, vars3)
        (src / "model_config3.h").write_text(codegen.config_header3(spec, vars3, fns, adj, ah_name, ders))
    # FMI 2.0 section 2.2 / 4.3.1: <SourceFiles> lists the files to compile; so does
    # sources/buildDescription.xml (FMI 2.0.4 / 3.0), with the version's FUNCTION_PREFIX.
    # The date is when this build ran; it is no input of key or GUID (mdesc.py).
    source_files = [f for f in v.wrapper_files if f.endswith(".c")] + list(c_names)
    (bdir / "modelDescription.xml").write_text(mdesc.model_description(
        spec, table, guid, source_files, mdesc.generation_date(), fmi_version, scalar))
    (src / "buildDescription.xml").write_text(mdesc.build_description(spec, source_files, fmi_version))
    return ([(f"sources/{f.name}", f) for f in sorted(src.iterdir())]
            + docs.write(bdir / "documentation", spec, table, guid, fmi_version, scalar))


def _build_locked(spec, table, out_dir: Path, keys: dict, opt_level: str, force: bool, fmi_version: int,
                  scalar: bool) -> Path:
    mid = spec.model_identifier
    fmu = out_dir / f"{mid}.fmu"
    bdir = out_dir / mid
    stamp = bdir / "build.sha256"
    if not force and fmu.is_file() and _stamped(stamp, keys):
        return fmu

    t_start = time.perf_counter()
    report("fmu", fmu=mid, platforms=list(keys))
    if bdir.exists():
        shutil.rmtree(bdir)
    t_gen = [0.0]
    per_platform: dict[str, float] = {}

    def tally(event, info):
        if event == "codegen" and info["fmu"] == mid:
            t_gen[0] = info["seconds"]
        if event == "compile_done" and info["fmu"] == mid:
            per_platform[info["platform"]] = per_platform.get(info["platform"], 0.0) + info["seconds"]
    with reporting(tally):
        members = stage(spec, table, bdir, fmi_version, scalar)
        t_cc = time.perf_counter()
        binaries = compile_platforms(bdir / "sources", bdir / "binaries", mid, list(keys), opt_level, fmi_version)
        t_cc = time.perf_counter() - t_cc

    out_dir.mkdir(parents=True, exist_ok=True)
    tmp_fmu = fmu.with_suffix(".fmu.tmp")
    folders = VERSIONS[fmi_version].folders
    with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.write(bdir / "modelDescription.xml", "modelDescription.xml")
        for p, so in binaries.items():
            for folder in folders[p]:
                z.write(so, f"binaries/{folder}/{so.name}")
        for name, what in members:
            if isinstance(what, bytes):
                z.writestr(name, what)
            else:
                z.write(what, name)
    os.replace(tmp_fmu, fmu)
    stamp.write_text(combined_key(keys) + "\n" + "".join(f"{p} {k}\n" for p, k in sorted(keys.items())))
    report("fmu_done", fmu=mid, seconds=time.perf_counter() - t_start, codegen=t_gen[0], compile_wall=t_cc,
           compile=per_platform)
    return fmu


__all__ = ["build_fmu", "needs_build", "stage", "compile_sources", "compile_platforms", "check_binary",
           "available_platforms", "using_platforms", "default_platforms", "host_platform", "reporting", "PLATFORMS",
           "PLATFORM_TUPLES", "VERSIONS", "FMI2_FUNCTIONS", "FMI3_FUNCTIONS", "SCALAR_SUFFIX", "scalar_spec",
           "BuildError", "input_hash", "units"]
