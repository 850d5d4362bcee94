"""The online path stands alone: the service and a plan import nothing of training, evaluation
or plotting (a fresh interpreter, so what other tests imported does not count)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

PROBE = """
import json, sys
import br2lab.service.app
from br2lab.control.planner import Planner
from br2lab.physics.modelfile import load_model
from br2lab.service.schemas import PAPER_WAYPOINTS
plan = Planner(load_model().model).plan(PAPER_WAYPOINTS[:1], 6.0)
assert plan.policy == "improved" and plan.steps
print(json.dumps(sorted(sys.modules)))
"""

FORBIDDEN = ("br2lab.learning", "matplotlib", "gymnasium")


@pytest.mark.slow
def test_service_and_planning_import_no_training_reporting_or_plotting():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         timeout=300, check=True)
    modules = json.loads(out.stdout.strip().splitlines()[-1])
    assert "br2lab.control.rollout" in modules            # the probe did plan with a policy
    loaded = [m for m in modules if m.split(".")[0] in FORBIDDEN or m.startswith(FORBIDDEN)]
    assert loaded == []
