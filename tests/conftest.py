import os
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
THESIS = ROOT / "config" / "thesis.toml"

# The suite never writes into the user's home (matplotlib's and rerun's config and caches) and never
# phones home: every process it starts inherits these.
_SANDBOX = Path(tempfile.mkdtemp(prefix="etswarm-tests-home-"))
for _var in ("XDG_CONFIG_HOME", "XDG_CACHE_HOME", "XDG_DATA_HOME"):
    os.environ[_var] = str(_SANDBOX / _var.lower())
os.environ["MPLCONFIGDIR"] = str(_SANDBOX / "matplotlib")
os.environ["RERUN_ANALYTICS"] = "0"
# The tests read a run's figures and recording as soon as `etswarm simulate` returns; the default (written
# in the background after the command returns) is tested by itself in test_background.py.
os.environ["ETSWARM_WAIT"] = "1"


@pytest.fixture
def thesis_path():
    return THESIS


def short_thesis(duration=1.5, **kw):
    from etswarm import scenario

    overrides = [f"duration={duration}"] + [f"{k}={v}" for k, v in kw.pop("set", {}).items()]
    return scenario.load(THESIS, overrides=overrides, **kw)
