"""``POST /plan``'s reply is encoded where the plan is computed (``planning.plan_json``): it is the
plan the planner makes, number for number, in the shape ``PressurePlanOut`` documents; and what
the service's planning and reading workers send back, errors included, is what the caller gets.
(``tests/test_bench.py`` checks the same against real worker processes, ``plans_identical``.)"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from br2lab.control.planner import Planner
from br2lab.physics.modelfile import load_model
from br2lab.runs.store import RunNotFound
from br2lab.service.schemas import PAPER_WAYPOINTS, PressurePlanOut
from br2lab.service.workers import WorkerPool


@pytest.fixture(scope="module")
def planner():
    return Planner(load_model().model)


@pytest.mark.parametrize("body", [
    {"waypoints": PAPER_WAYPOINTS, "load_g": 0, "method": "exact"},
    {"waypoints": PAPER_WAYPOINTS, "load_g": 6.3},                       # the policy
    {"waypoints": PAPER_WAYPOINTS[:2], "load_g": 12, "continuous": True, "tolerance_m": 0.002},
])
def test_the_reply_is_the_planners_plan_number_for_number(client, planner, body):
    reply = client.post("/plan", json=body)
    assert reply.status_code == 200 and reply.headers["content-type"] == "application/json"
    plan = planner.plan(body["waypoints"], body["load_g"], method=body.get("method", "policy"),
                        continuous=body.get("continuous", False),
                        tolerance_m=body.get("tolerance_m", 0.015))
    assert reply.json() == json.loads(json.dumps(plan.to_dict()))       # floats exactly
    expected = dataclasses.asdict(plan)                # tuples stay tuples; plus the aliases
    for key in ("steps", "waypoints"):
        expected[key] = tuple(row | {f"{c}_kpa": v for c, v in row["pressures_kpa"].items()}
                              for row in expected[key])
    assert plan.to_dict() == expected
    assert list(reply.json()) == list(PressurePlanOut.model_fields)     # the documented shape


def _raise_run_not_found(state, run_id):
    raise RunNotFound(run_id)


def _raise_unpicklable(state):
    class Local(Exception):
        pass
    raise Local("made here")


def _echo(state, *args):
    return state, args


def test_a_worker_answers_with_its_value_or_raises_its_error():
    pool = WorkerPool("test", np.array, ([1.0, 2.0],), workers=1)
    try:
        state, args = pool.call(_echo, "a", 3)
        assert state.tolist() == [1.0, 2.0] and args == ("a", 3)
        with pytest.raises(RunNotFound):              # an error of the service's, as it is
            pool.call(_raise_run_not_found, 7)
        with pytest.raises(RuntimeError, match="Local: made here"):   # one that cannot travel
            pool.call(_raise_unpicklable)
        assert pool.call(_echo)[1] == ()               # and the worker still answers
    finally:
        pool.close()
