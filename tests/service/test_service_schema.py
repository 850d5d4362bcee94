"""Schemathesis, a few hundred cases over every operation of a real ``br2lab serve``
(``bench/api_fuzz.py --quick``: 20 cases per operation; the few-thousand-case run is the
benchmark): no server error, no status code or content type the schema does not document, no
other check failed but ``ST202`` (a schema-valid request refused for what the schema cannot say,
e.g. a target out of the arm's reach)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

BENCH = Path(__file__).resolve().parents[2] / "bench" / "api_fuzz.py"


def test_schemathesis_finds_no_server_error_and_nothing_undocumented():
    pytest.importorskip("schemathesis")
    run = subprocess.run([sys.executable, str(BENCH), "--quick", "--json"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["operations_tested"] >= 17 and result["test_cases"] >= 300, result
    assert result["server_errors"] == 0 and result["undocumented_status_codes"] == 0, result
    assert result["errors"] == 0, result
    assert set(result["failures"]) <= {"ST202"}, result["failures"]
