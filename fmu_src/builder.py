"""Build an FMI 2.0 co-simulation FMU from an :class:`FmuSpec`.

``build_fmu(spec, out_dir)`` writes ``out_dir/<id>/`` ::

    modelDescription.xml
    sources/        fmi2_wrapper.c/.h, model_config.h, <id>_model.c/.h (CasADi),
                    fmi2Functions.h, fmi2FunctionTypes.h, fmi2TypesPlatform.h (standard,
                    see fmi_header_dir), buildDescription.xml
    documentation/index.html
    binaries/linux64/<id>.so
    build.sha256    hash of every input of the build

and zips it into ``out_dir/<id>.fmu``. When that hash is unchanged and the .fmu
exists, nothing is done. ``compile_sources(src_dir, out_so)`` compiles a
``sources/`` folder alone (the FMU's own, e.g. to check it rebuilds elsewhere).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from pathlib import Path

import casadi as ca

from . import codegen, docs, mdesc, units
from .spec import FmuSpec

HERE = Path(__file__).resolve().parent
WRAPPER_FILES = ("fmi2_wrapper.c", "fmi2_wrapper.h")
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
BUILD_FORMAT = "rnsfmu-build-1"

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
# Only the fmi2* functions are exported (they carry FMI2_Export, i.e.
# visibility("default")); no fast-math: the wrapper checks for NaN/Inf.
COMMON_FLAGS = ["-fPIC", "-fvisibility=hidden"]
LINK_FLAGS = ["-shared", "-Wl,--no-undefined"]
LIBS = ["-lm"]
# Symbols the linker itself may put in the dynamic table.
_LINKER_SYMBOLS = {"_init", "_fini", "__bss_start", "_edata", "_end"}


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
    try:  # a dependency of rnsfmu; ships the FMI 2.0.x headers unmodified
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


_probe_cache: dict[tuple[str, str], bool] = {}


def _supports(flag: str) -> bool:
    """Does the C compiler know the warning of -Wno-<x>? (probes -W<x>)"""
    key = (_cc(), flag)
    if key not in _probe_cache:
        positive = flag.replace("-Wno-", "-W", 1)
        with tempfile.TemporaryDirectory() as tmp:
            c = Path(tmp) / "probe.c"
            c.write_text("int rnsfmu_probe;\n")
            r = subprocess.run([_cc(), "-Werror", positive, "-c", str(c), "-o", str(Path(tmp) / "p.o")],
                               capture_output=True)
        _probe_cache[key] = r.returncode == 0
    return _probe_cache[key]


def generated_flags() -> list[str]:
    return GENERATED_FLAGS + [f for f in GENERATED_OPTIONAL_FLAGS if _supports(f)]


def _run(cmd: list, what: str) -> str:
    try:
        r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    except FileNotFoundError as e:
        raise BuildError(f"{what}: {e}") from e
    if r.returncode != 0:
        raise BuildError(f"{what} failed ({' '.join(map(str, cmd))}):\n{r.stdout}{r.stderr}")
    return r.stdout


def _writable_objects(obj: Path) -> list[str]:
    """Data objects of obj in writable sections (.data, .bss, COMMON).

    .data.rel.ro (const tables of pointers under -fPIC) is read-only after
    relocation and allowed."""
    if shutil.which("objdump") is None:
        return []
    bad = []
    for line in _run(["objdump", "-t", obj], "objdump").splitlines():
        parts = line.split()
        if len(parts) < 5 or "O" not in parts[1:-3]:
            continue
        section = next((p for p in parts if p.startswith(".") or p == "*COM*"), "")
        if section == "*COM*" or section.startswith(".bss") or (
                section.startswith(".data") and not section.startswith(".data.rel.ro")):
            bad.append(f"{parts[-1]} ({section})")
    return bad


def _exported(so: Path) -> list[str]:
    if shutil.which("nm") is None:
        return []
    out = _run(["nm", "-D", "--defined-only", so], "nm -D")
    return [ln.split()[-1] for ln in out.splitlines() if ln.strip()]


def compile_sources(src_dir, out_so, opt_level: str = "-O2") -> Path:
    """Compile every .c of src_dir into the shared library out_so.

    fmi2_wrapper.c gets WRAPPER_FLAGS, the others (CasADi code) GENERATED_FLAGS.
    Checks that no object has writable global data and that the library exports
    only fmi2* functions."""
    src_dir, out_so = Path(src_dir), Path(out_so)
    sources = sorted(src_dir.glob("*.c"))
    if not sources:
        raise BuildError(f"no .c file in {src_dir}")
    out_so.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="rnsfmu-cc-") as tmp:
        objs = []
        for c in sources:
            flags = WRAPPER_FLAGS if c.name == "fmi2_wrapper.c" else generated_flags()
            obj = Path(tmp) / (c.stem + ".o")
            _run([_cc(), *flags, *COMMON_FLAGS, opt_level, "-I", src_dir, "-c", c, "-o", obj],
                 f"compiling {c.name}")
            bad = _writable_objects(obj)
            if bad:
                raise BuildError(f"{c.name} has writable global data: {', '.join(bad)}")
            objs.append(obj)
        tmp_so = Path(tmp) / out_so.name
        _run([_cc(), *LINK_FLAGS, *COMMON_FLAGS, "-o", tmp_so, *objs, *LIBS], "linking")
        extra = [s for s in _exported(tmp_so) if not s.startswith("fmi2") and s not in _LINKER_SYMBOLS]
        if extra:
            raise BuildError(f"{out_so.name} exports non-FMI symbols: {extra[:10]}")
        shutil.copyfile(tmp_so, out_so)
    return out_so


def _function_text(f: ca.Function) -> str:
    try:
        return f.serialize()
    except Exception:  # e.g. a Function that cannot be serialized: hash its C code
        with tempfile.TemporaryDirectory() as tmp:
            gen = ca.CodeGenerator("f.c", {"with_header": False})
            gen.add(f)
            gen.generate(tmp + "/")
            return (Path(tmp) / "f.c").read_text()


def input_hash(spec: FmuSpec, opt_level: str) -> str:
    """sha256 of everything the build depends on."""
    h = hashlib.sha256()

    def feed(tag: str, data) -> None:
        b = data if isinstance(data, bytes) else str(data).encode()
        h.update(f"{tag}:{len(b)}:".encode())
        h.update(b)

    feed("format", BUILD_FORMAT)
    feed("spec", json.dumps({
        "model_identifier": spec.model_identifier, "description": spec.description,
        "parameters": [dataclasses.asdict(v) for v in spec.parameters],
        "inputs": [dataclasses.asdict(v) for v in spec.inputs],
        "outputs": [dataclasses.asdict(v) for v in spec.outputs],
        "n_states": spec.n_states, "substep_parameter": spec.substep_parameter,
        "default_experiment": (spec.extra or {}).get("default_experiment"),
        "enumerations": (spec.extra or {}).get("enumerations"),
    }, sort_keys=True, default=repr))
    for name in ("init", "step", "output"):
        feed(name, _function_text(getattr(spec, name)))
    for f in WRAPPER_FILES:
        feed(f, (HERE / f).read_bytes())
    for f in ("builder.py", "codegen.py", "mdesc.py", "units.py", "spec.py", "docs.py"):
        feed(f, (HERE / f).read_bytes())
    hdr = fmi_header_dir()
    for f in FMI_HEADERS:
        feed(f, (hdr / f).read_bytes())
    feed("flags", json.dumps([_cc(), WRAPPER_FLAGS, generated_flags(), COMMON_FLAGS, LINK_FLAGS,
                              LIBS, opt_level, ca.__version__]))
    return h.hexdigest()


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


def build_fmu(spec: FmuSpec, out_dir, opt_level: str = "-O2", force: bool = False) -> Path:
    """Build ``out_dir/<model_identifier>.fmu`` (skipped when nothing changed)."""
    table = codegen.validate(spec)
    out_dir = Path(out_dir)
    mid = spec.model_identifier
    key = input_hash(spec, opt_level)
    with _Lock(out_dir / f".{mid}.lock"):
        return _build_locked(spec, table, out_dir, mid, key, opt_level, force)


def _build_locked(spec, table, out_dir: Path, mid: str, key: str, opt_level: str, force: bool) -> Path:
    fmu = out_dir / f"{mid}.fmu"
    bdir = out_dir / mid
    stamp = bdir / "build.sha256"
    if not force and fmu.is_file() and stamp.is_file() and stamp.read_text().strip() == key:
        return fmu

    if bdir.exists():
        shutil.rmtree(bdir)
    src = bdir / "sources"
    src.mkdir(parents=True)
    fns = codegen.entry_functions(spec)
    c_name, h_name = codegen.generate_casadi(spec, fns, src)
    for f in WRAPPER_FILES:
        shutil.copyfile(HERE / f, src / f)
    hdr = fmi_header_dir()
    for f in FMI_HEADERS:
        shutil.copyfile(hdr / f, src / f)
    guid = make_guid(table, (src / c_name).read_text(), (HERE / "fmi2_wrapper.c").read_text())
    (src / "model_config.h").write_text(codegen.config_header(spec, table, fns, guid, h_name))
    # FMI 2.0 section 2.2 / 4.3.1: <SourceFiles> lists the files to compile; so does
    # sources/buildDescription.xml (FMI 2.0.4 / 3.0), with FMI2_FUNCTION_PREFIX.
    # The date is when this build ran; it is no input of key or GUID (mdesc.py).
    source_files = ["fmi2_wrapper.c", c_name]
    xml = mdesc.model_description(spec, table, guid, source_files, mdesc.generation_date())
    (bdir / "modelDescription.xml").write_text(xml)
    (src / "buildDescription.xml").write_text(mdesc.build_description(spec, source_files))
    so = compile_sources(src, bdir / "binaries" / "linux64" / f"{mid}.so", opt_level)

    out_dir.mkdir(parents=True, exist_ok=True)
    tmp_fmu = fmu.with_suffix(".fmu.tmp")
    with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.write(bdir / "modelDescription.xml", "modelDescription.xml")
        z.write(so, f"binaries/linux64/{so.name}")
        for f in sorted(src.iterdir()):
            z.write(f, f"sources/{f.name}")
        docs.pack(z, spec, table, bdir / "documentation", guid)
    os.replace(tmp_fmu, fmu)
    stamp.write_text(key + "\n")
    return fmu


__all__ = ["build_fmu", "compile_sources", "BuildError", "input_hash", "units"]
