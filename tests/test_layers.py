"""The layers point down (docs/architecture.md), read off the sources with ``ast`` (nothing imported):

* the family of a run is decided by the registry (``rnsfmu.family``) and acted on by each family's own modules
  (``Family.modules``, ``rnsfmu/families/``): no other module compares a family;
* ``fmu_src/`` and ``ssp/`` (the generic FMI and SSP machinery) import nothing of the study layer (``rnsfmu/``);
* the modules of every package (``fmu_src/`` too) import one another without a circle, the imports inside
  functions counted (a lazy import is a dependency too);
* ``fmu_src/``'s modules use no private name of another module and import at their top (but LAZY);
* one ``.ssp`` reader: no module outside ``ssp/`` opens an archive with ``zipfile``.
The checks are tried on crafted sources too, so a broken check cannot pass by finding nothing."""
import ast
import re
from pathlib import Path

import pytest

from rnsfmu import family

ROOT = Path(__file__).resolve().parent.parent
# folder -> import name (pyproject.toml's package-dir)
PACKAGES = {"rnsfmu": "rnsfmu", "plant": "rnsfmu.plant", "controller": "rnsfmu.controller", "fmu_src": "rnsfmu.fmu",
            "ssp": "rnsfmu.ssp"}
FAMILY_NAMES = tuple(family.FAMILIES)
# a comparison with a family: `family == x`, `x.family != y`, `== "spatial"`, `"flex" !=`, `in ("planar", ...)`
_NAMES = "|".join(FAMILY_NAMES)
FAMILY_TEST = re.compile(rf"""family\)?\s*(==|!=|\bin\b|\bnot in\b)|(==|!=)\s*["']({_NAMES})["']|["']({_NAMES})["']\s*(==|!=)"""
                         rf"""|\bin\s*[(\[{{]\s*["']({_NAMES})["']""")


def modules() -> dict[str, Path]:
    """import name -> file of every module of the project's packages."""
    out = {}
    for folder, name in PACKAGES.items():
        for f in sorted((ROOT / folder).rglob("*.py")):
            rel = f.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([name, *parts])] = f
    return out


def imports(name: str, path: Path, known) -> set[str]:
    """The project modules ``name`` (file ``path``) imports anywhere in it (top level and inside functions)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module
            subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known]
            # `from . import x` imports the module x; `from .m import f` the module m
            out.update(subs if subs and len(subs) == len(node.names) else [base, *subs])
    return {m for m in out if m in known and m != name}


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {m: imports(m, f, mods) for m, f in mods.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))
    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def private_uses(name: str, text: str, known) -> list[str]:
    """The private names (``_x``, not dunder) of other project modules that module ``name`` imports or reads
    off an imported module."""
    package = name.rsplit(".", 1)[0] if not name.endswith("__init__") else name
    tree = ast.parse(text)
    aliases, out = {}, []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = (".".join(package.split(".")[:len(package.split(".")) - (node.level - 1)]
                             + ([node.module] if node.module else [])) if node.level else node.module)
            for a in node.names:
                if f"{base}.{a.name}" in known:            # `from . import x`: the module x
                    aliases[a.asname or a.name] = f"{base}.{a.name}"
                elif base in known and a.name.startswith("_") and not a.name.startswith("__"):
                    out.append(f"{base}.{a.name}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name in known and a.asname:
                    aliases[a.asname] = a.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                and node.attr.startswith("_") and not node.attr.startswith("__")
                and aliases[node.value.id] != name):
            out.append(f"{aliases[node.value.id]}.{node.attr}")
    return sorted(set(out))


# imports a module of fmu_src/ may make inside a function: heavy to import (matplotlib: only for an icon) or
# optional (the packages searched for the FMI 2.0 headers, POSIX's fcntl)
LAZY = {"matplotlib", "matplotlib.figure", "fmu_manipulation_toolbox", "fmpy", "fcntl"}


def inner_imports(text: str) -> list[str]:
    """The modules imported inside a function or class of ``text`` (relative ones with their leading dots)."""
    out = []
    for top in ast.parse(text).body:
        if isinstance(top, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            for node in ast.walk(top):
                if isinstance(node, ast.Import):
                    out += [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom):
                    out.append("." * node.level + (node.module or ""))
    return out


def family_tests(text: str) -> list[str]:
    """The lines of ``text`` (comments and docstrings left out) that compare a family."""
    code = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.Compare,)):
            code.update(range(node.lineno, node.end_lineno + 1))
    lines = text.splitlines()
    return [lines[i - 1].strip() for i in sorted(code) if FAMILY_TEST.search(lines[i - 1].split("#", 1)[0])]


def family_modules() -> set[str]:
    out = {"rnsfmu.family"} | {m for m in modules() if m.startswith("rnsfmu.families")}
    for fam in family.families():
        out.update(fam.modules)
    return out


# ------------------------------------------------------------------ the checks tried on crafted input

def test_the_checks_find_what_they_look_for():
    known = {"rnsfmu.fmu.models", "rnsfmu.fmu.builder", "rnsfmu.fmu.flex"}
    assert private_uses("rnsfmu.fmu.flex", "from .models import _joint_vars, law\n", known) == \
        ["rnsfmu.fmu.models._joint_vars"]
    assert private_uses("rnsfmu.fmu.flex", "from . import builder\nk = builder._base_hash(s)\n", known) == \
        ["rnsfmu.fmu.builder._base_hash"]
    assert private_uses("rnsfmu.fmu.flex", "from . import builder\nk = builder.input_hash(s)\n", known) == []
    assert inner_imports("def f():\n    from .builder import build_fmu\n    import matplotlib\n") == \
        [".builder", "matplotlib"]
    assert inner_imports("import os\nfrom .x import y\n") == []
    assert family_tests('if s.family == "spatial":\n    pass\n')
    assert family_tests('x = scenario_family(n) != "flex"\n')
    assert family_tests('ok = "planar" == kind\n')
    assert family_tests('ok = fam in ("planar", "flex")\n')
    assert family_tests('ok = s.family in names\n')
    assert not family_tests('# if s.family == "spatial"\nx = 1\n')
    assert not family_tests('"""s.family == "spatial" in a docstring"""\n')
    assert not family_tests('x = {"family": s.family}\n')
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
    known = {"rnsfmu.ssp", "rnsfmu.ssp.archive", "rnsfmu.ssp.runner", "rnsfmu.scenarios"}
    src = ROOT / "build" / "_layers_probe.py"
    src.parent.mkdir(exist_ok=True)
    try:
        src.write_text("from . import archive\ndef f():\n    from ..scenarios import load_scenario\n")
        assert imports("rnsfmu.ssp.runner", src, known) == {"rnsfmu.ssp.archive", "rnsfmu.scenarios"}
    finally:
        src.unlink()


# ------------------------------------------------------------------ the project

def test_the_family_is_decided_by_the_registry_only():
    allowed = family_modules()
    found = {}
    for name, path in modules().items():
        if name in allowed:
            continue
        hits = family_tests(path.read_text(encoding="utf-8"))
        if hits:
            found[name] = hits
    assert not found, f"family tests outside rnsfmu.family and the families' modules: {found}"


def test_every_family_module_exists():
    mods = modules()
    for fam in family.families():
        assert set(fam.modules) <= set(mods), (fam.name, set(fam.modules) - set(mods))
        assert f"rnsfmu.families.{fam.name}" in mods


def test_fmu_and_ssp_import_nothing_of_the_study_layer():
    mods = modules()
    study = {m for m in mods if m.startswith("rnsfmu.") and mods[m].parent == ROOT / "rnsfmu"} | \
        {m for m in mods if m.startswith("rnsfmu.families")} | {"rnsfmu"}
    bad = {}
    for name, path in mods.items():
        if name.startswith(("rnsfmu.fmu", "rnsfmu.ssp")):
            up = imports(name, path, mods) & study
            if up:
                bad[name] = sorted(up)
    assert not bad, f"the FMI/SSP layers import the study layer: {bad}"


def test_no_import_cycle():
    assert cycles(graph()) == []


def test_fmu_modules_use_no_private_name_of_another():
    """fmu_src/'s modules name nothing private of another project module: no ``from .x import _y``, no
    ``x._y`` of an imported module (what one module offers another is public)."""
    mods = modules()
    bad = {name: hits for name, path in mods.items() if name.startswith("rnsfmu.fmu")
           for hits in [private_uses(name, path.read_text(encoding="utf-8"), mods)] if hits}
    assert bad == {}


def test_fmu_modules_import_at_the_top():
    """fmu_src/'s imports stand at the top of each module; only the heavy or optional ones (LAZY) inside."""
    bad = {name: inner for name, path in modules().items() if name.startswith("rnsfmu.fmu")
           for inner in [[m for m in inner_imports(path.read_text(encoding="utf-8")) if m not in LAZY]] if inner}
    assert bad == {}


def test_one_ssp_reader():
    """Only ssp/ opens an archive (``zipfile``): the study layer reads an .ssp through ``rnsfmu.ssp``'s vetted
    reader."""
    bad = [name for name, path in modules().items() if name.startswith("rnsfmu.") and
           mods_folder(path) == "rnsfmu" and re.search(r"^\s*(import zipfile|from zipfile import)",
                                                        path.read_text(encoding="utf-8"), re.M)]
    assert bad == []


def mods_folder(path: Path) -> str:
    return path.relative_to(ROOT).parts[0]


@pytest.mark.parametrize("name", FAMILY_NAMES)
def test_registry_returns_each_family_once(name):
    fam = family.get(name)
    assert fam.name == name and family.get(name) is fam
    with pytest.raises(ValueError, match="unknown family"):
        family.get(name + "x")
