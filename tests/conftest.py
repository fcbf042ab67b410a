"""Shared fixtures: the project's FMUs, built once per test session into build/fmus (skipped when up to date)."""
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "build" / "fmus"


@pytest.fixture(scope="session")
def fmus() -> dict:
    """model identifier -> path of the .fmu, for the plant, both controllers and the trajectory."""
    from rnsfmu.fmu.models import build_all
    return build_all(FMU_DIR)


@pytest.fixture
def record():
    """Print measured worst values (shown with ``pytest -s``)."""
    def _record(title, values):
        print(f"\n[{title}] " + ", ".join(f"{k}: {v:.3g}" for k, v in values.items()))
    return _record


def pytest_addoption(parser):
    parser.addoption("--long", action="store_true", default=False,
                     help="long mode: thousands of fuzzer sequences per FMU (tests/test_fuzz.py)")


@pytest.fixture(scope="session")
def long_mode(request) -> bool:
    """True under ``pytest --long``."""
    return bool(request.config.getoption("--long"))
