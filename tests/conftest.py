import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
THESIS = ROOT / "config" / "thesis.toml"

# rerun: never phone home or write into the user's home from the test suite
os.environ.setdefault("RERUN_ANALYTICS", "0")


@pytest.fixture
def thesis_path():
    return THESIS


def short_thesis(duration=1.5, **kw):
    from etswarm import scenario

    overrides = [f"duration={duration}"] + [f"{k}={v}" for k, v in kw.pop("set", {}).items()]
    return scenario.load(THESIS, overrides=overrides, **kw)
