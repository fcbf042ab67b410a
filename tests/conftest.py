"""Shared fixtures: the project's FMUs, built once per test session into build/fmus (skipped when up to date).

The CLI's build folder (``rnsfmu.engines.build_dir``: --build-dir, else $RNSFMU_BUILD_DIR, else the user cache) is
the repository's build/ in every test, so the commands the tests run reuse these FMUs (and so does .ci/run's
``rnsfmu build``)."""
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "build" / "fmus"
os.environ["RNSFMU_BUILD_DIR"] = str(ROOT / "build")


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
