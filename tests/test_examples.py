"""The examples run as a lab would run them, from a fresh clone: ``examples/table2.py`` starts
its own service on the simulated rig and prints the paper's numbers beside ours."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_table2_example_prints_ours_beside_the_papers(tmp_path):
    out = tmp_path / "table2.json"
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "table2.py"), "--method",
                           "exact", "--settle", "0.05", "--json", str(out)],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    reports = json.loads(out.read_text())
    assert sorted(reports, key=float) == ["0", "6", "9", "12"]
    assert all(len(r["waypoints"]) == 4 and all(w["measured_error_cm"] is not None
                                                for w in r["waypoints"])
               for r in reports.values())
    assert [r["load_g"] for r in reports.values()] == [0, 6, 9, 12]
    lines = proc.stdout.splitlines()
    rows = [line for line in lines if line[:4].strip() in {"0", "6", "9", "12"} and "|" in line]
    assert len(rows) == 16                                    # paper columns: shipped data
    assert "(48.26, 55.15)" in rows[0] and rows[0].split("|")[2].split()[-1] == "3.35"
    assert "prototype 3.05 ± 0.97 cm" in proc.stdout
    assert any("step 1 (waypoint 1" in line for line in lines)              # it shows progress
