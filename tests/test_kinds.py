"""The laws' kinds and options are defined once (controller/kinds.py), the generic helpers once (controller/linalg.py,
plant/algebra.py), and no module of controller/ or plant/ imports another's private names.

Read off the sources with ``ast`` (as tests/test_layers.py does), and the one kind check tried on every law."""
import ast
from pathlib import Path

import pytest

from rnsfmu.controller import kinds, laws, spatial
from rnsfmu.controller.flex import build_flex_controller
from rnsfmu.plant import ArmModel, paper_arm
from rnsfmu.plant.description import DescriptionError

ROOT = Path(__file__).resolve().parent.parent
KIND_VALUES = {"rns", "os"}


def sources(*folders):
    for folder in folders:
        for f in sorted((ROOT / folder).rglob("*.py")):
            yield f, ast.parse(f.read_text(encoding="utf-8"))


def literal(node):
    try:
        return ast.literal_eval(node)
    except (ValueError, SyntaxError, TypeError):
        return None


def definitions(tree):
    """(name, value) of every assignment of a literal in ``tree``."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                if isinstance(t, ast.Name):
                    yield t.id, literal(node.value)


def private_imports(tree):
    """The names ``from .x import _y`` brings from another module of the project (relative imports)."""
    return [(node.module, a.name) for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.level
            for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]


def test_the_checks_find_what_they_look_for():
    tree = ast.parse('K = ("rns", "os")\nM: dict = {"consistent": 0, "delayed": 1, "zero": 2}\n'
                     'from .laws import _cond_spd2, KINDS\nfrom . import __version__\n')
    assert dict(definitions(tree)) == {"K": ("rns", "os"), "M": kinds.FB_MODES}
    assert private_imports(tree) == [("laws", "_cond_spd2")]


def test_kinds_and_fb_modes_defined_once():
    found = []
    for f, tree in sources("controller", "plant", "rnsfmu", "fmu_src", "ssp"):
        for name, value in definitions(tree):
            if isinstance(value, (tuple, list, set)) and set(value) == KIND_VALUES and len(value) == 2:
                found.append((f.relative_to(ROOT).as_posix(), name))
            if value == kinds.FB_MODES:
                found.append((f.relative_to(ROOT).as_posix(), name))
    assert sorted(found) == [("controller/kinds.py", "FB_MODES"), ("controller/kinds.py", "KINDS")]
    assert laws.KINDS is kinds.KINDS and spatial.KINDS is kinds.KINDS


def test_no_private_imports_across_modules():
    bad = {f.relative_to(ROOT).as_posix(): private_imports(tree) for f, tree in sources("controller", "plant")}
    assert {k: v for k, v in bad.items() if v} == {}


@pytest.mark.parametrize("build", [
    lambda k: laws.controller_parameters(k),
    lambda k: laws.Controller(ArmModel(paper_arm()), k),
    lambda k: build_flex_controller(ArmModel(paper_arm()), k),
    lambda k: spatial.SpatialController(None, k),          # the kind is checked before the arm is used
], ids=["controller_parameters", "Controller", "flex", "SpatialController"])
def test_every_law_checks_its_kind_the_same_way(build):
    with pytest.raises(DescriptionError, match=r"unknown controller kind 'osc'; expected one of \('rns', 'os'\)"):
        build("osc")
    assert kinds.check_kind("os") == "os"
