"""Booleans are not numbers anywhere a request carries one (nor strings, nor 2.0 for an
integer): pydantic's lax mode read ``"step": true`` as step 1, ``"load_g": "6"`` as 6 g and
``"continuous": 1`` as true, and a plan handed in was read with float() and int(), so a step's
``"bend_kpa": true`` became 1 kPa. Each is a 422 naming the field, before anything runs."""

from __future__ import annotations

import pytest

from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import AUTH

ONE = [PAPER_WAYPOINTS[0]]


@pytest.mark.parametrize("path, body, where", [
    ("/plan", {"waypoints": [[True, -0.01, -0.3]]}, ["waypoints", 0, 0]),
    ("/plan", {"waypoints": [["0.07", -0.01, -0.3]]}, ["waypoints", 0, 0]),
    ("/plan", {"waypoints": ONE, "load_g": True}, ["load_g"]),
    ("/plan", {"waypoints": ONE, "load_g": "6"}, ["load_g"]),
    ("/plan", {"waypoints": ONE, "continuous": 1}, ["continuous"]),
    ("/plan", {"waypoints": ONE, "tolerance_m": False}, ["tolerance_m"]),
    ("/runs", {"waypoints": ONE, "load_g": 0, "settle_s": True}, ["settle_s"]),
    ("/runs", {"waypoints": ONE, "load_g": 0, "feedback": {"max_corrections": True}},
     ["feedback", "max_corrections"]),
    ("/runs", {"waypoints": ONE, "load_g": 0, "feedback": {"tolerance_m": "0.001"}},
     ["feedback", "tolerance_m"]),
    ("/calibrations", {"load_g": 0, "points": True}, ["points"]),
    ("/calibrations", {"load_g": 0, "points": 12.0}, ["points"]),
    ("/calibrations", {"load_g": 0, "seed": False}, ["seed"]),
    ("/load-estimates", {"points": "7"}, ["points"]),
    ("/models", {"name": "x", "runs": [1], "folds": True}, ["folds"]),
])
def test_a_bool_or_a_string_is_not_a_number_in_any_body(client, path, body, where):
    reply = client.post(path, json=body, headers=AUTH)
    assert reply.status_code == 422, reply.text
    assert reply.json()["detail"][0]["loc"][1:] == where
    assert client.get("/runs").json() == []


@pytest.mark.parametrize("change, message", [
    (lambda p: p["steps"][0].update(bend_kpa=True), "steps.0.bend_kpa = True must be a number"),
    (lambda p: p["steps"][0].update(rot1_kpa="12"), "steps.0.rot1_kpa = '12' must be a number"),
    (lambda p: p["steps"][1].update(step=1.0), "steps.1.step = 1.0 must be an integer"),
    (lambda p: p["steps"][0].update(waypoint=False), "steps.0.waypoint = False must be an integer"),
    (lambda p: p.update(load_g=True), "load_g = True must be a number"),
    (lambda p: p["waypoints"][0]["target_m"].__setitem__(2, True),
     "waypoints.0.target_m.2 = True must be a number"),
])
def test_a_plan_handed_in_carries_numbers(client, change, message):
    plan = client.post("/plan", json={"waypoints": ONE, "method": "exact"}).json()
    assert plan["steps"][0]["bend_kpa"] > 1 and len(plan["steps"]) >= 2
    change(plan)
    reply = client.post("/runs", json={"plan": plan}, headers=AUTH)
    assert reply.status_code == 422, reply.text
    (detail,) = reply.json()["detail"]
    assert detail["loc"] == ["body", "plan"] and message in detail["msg"]
    assert client.get("/runs").json() == []
