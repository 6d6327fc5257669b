"""The real-time soak (tools/soak_realtime.py) in CI: three minutes, every fault once (the link
cut, the source killed, a garbage burst, an impostor, a CPU load on every core), every check
passing. The 30-minute run is made by hand; its result is in docs/RELIABILITY.md."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import diffwam_exec

pytestmark = [pytest.mark.e2e, pytest.mark.soak, pytest.mark.realtime]

ROOT = Path(__file__).resolve().parents[3]
TOOL = ROOT / "tools" / "soak_realtime.py"


def test_three_minutes_in_real_time_with_every_fault(tmp_path):
    # The same diffwam_exec this process imported (the source tree or the installed package).
    package_parent = str(Path(diffwam_exec.__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [package_parent, os.environ.get("PYTHONPATH")])))
    done = subprocess.run([sys.executable, str(TOOL), "--duration", "180", "--fault-every-s", "20",
                           "--out", str(tmp_path)], capture_output=True, text=True, env=env, timeout=400)
    report = json.loads((tmp_path / "report.json").read_text())
    failed = [name for name, ok in report["checks"].items() if not ok]
    assert done.returncode == 0 and not failed, f"{failed}\n{done.stdout}\n{done.stderr[-3000:]}"
    assert {f["kind"] for f in report["faults"]} == {"link_cut", "source_kill", "garbage", "impostor", "cpu_load"}
    assert report["record_events_read"] == report["record_events_written"] > 0
    assert (tmp_path / "soak_realtime.png").exists() and (tmp_path / "report.md").exists()
