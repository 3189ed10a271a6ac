"""The library stays free of transport and viewer imports (STYLE.md: only wire.py may)."""

import subprocess
import sys


def test_core_modules_import_no_transport_or_viewer():
    code = (
        "import sys\n"
        "import etswarm.scenario, etswarm.analysis, etswarm.batch, etswarm.runfolder, etswarm.cli\n"
        "bad = sorted(m for m in ('zenoh', 'msgpack', 'rerun') if m in sys.modules)\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
