"""The arm contract of the REST API (issue 20): ``GET /arm``, plans' ``pressures_kpa`` beside
their generated ``<channel>_kpa`` aliases, and ``POST /tips`` (forward kinematics, batched),
on the BR² in use and on a two-segment model in the data folder."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from br2lab.physics.arm import LEGACY_ARM, load_arm
from br2lab.physics.model import RodModel
from br2lab.physics.modelfile import load_model, nominal_model_file, save_model
from br2lab.service.schemas import MAX_TIPS, PAPER_WAYPOINTS
from tests.service.svc import AUTH, FAST, fast_rig, make_client, wait_state

TWO = "br2-two-segment"


@pytest.fixture
def two_client(tmp_path):
    """A service on the BR² whose data folder also holds the two-segment arm's nominal model
    (as ``two``)."""
    save_model(dataclasses.replace(nominal_model_file(load_arm(TWO)), name="two"),
               tmp_path / "models" / "two.json")
    with make_client(tmp_path) as c:
        yield c


def test_get_arm_describes_the_arm_in_use(client):
    arm = load_arm(LEGACY_ARM)
    body = client.get("/arm").json()
    assert body["name"] == arm.name and body["hash"] == arm.structure_hash
    assert [c["name"] for c in body["channels"]] == list(arm.channel_names)
    for c, spec in zip(body["channels"], arm.channels):
        assert (c["kind"], c["segment"], c["limit_kpa"]) == (spec.kind, spec.segment,
                                                           spec.limit_kpa)
    assert body["exclusive"] == [list(g) for g in arm.exclusive]
    assert [s["channels"] for s in body["segments"]] == [list(s.channels) for s in arm.segments]
    assert body["lattice"]["axes"][0]["count"] == 51       # the paper's lattice
    assert "ArmOut" in client.get("/openapi.json").json()["components"]["schemas"]


def test_every_plan_step_and_waypoint_carries_pressures_by_channel(client):
    channels = [c["name"] for c in client.get("/arm").json()["channels"]]
    plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS, "method": "exact"}).json()
    for row in [*plan["steps"], *plan["waypoints"]]:
        assert list(row["pressures_kpa"]) == channels
        for c in channels:                                    # the generated aliases
            assert row[f"{c}_kpa"] == row["pressures_kpa"][c]
    last = plan["steps"][plan["waypoints"][0]["first_step"] + plan["waypoints"][0]["n_steps"]
                         - 1]
    assert plan["waypoints"][0]["pressures_kpa"] == last["pressures_kpa"]


def _adopted(client, plan) -> int:
    reply = client.post("/runs", json={"plan": plan, "settle_s": FAST}, headers=AUTH)
    assert reply.status_code == 202, reply.text
    return reply.json()["id"]


def test_a_plan_handed_in_by_channel_or_by_alias_runs_and_disagreeing_is_refused(client):
    plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "method": "exact"}
                       ).json()
    channels = list(plan["steps"][0]["pressures_kpa"])
    by_channel = {**plan, "steps": [{k: v for k, v in s.items()
                                     if not (k.endswith("_kpa") and k != "pressures_kpa")}
                                    for s in plan["steps"]]}
    by_alias = {**plan, "steps": [{k: v for k, v in s.items() if k != "pressures_kpa"}
                                  for s in plan["steps"]]}    # a plan of the first waves
    for given in (by_channel, by_alias):
        run = wait_state(client, _adopted(client, given), ("done", "failed"))
        assert run["state"] == "done", run["reason"]
        assert [s["pressures_kpa"] for s in run["plan"]["steps"]] == \
            [s["pressures_kpa"] for s in plan["steps"]]
    moved = dict(plan, steps=[dict(s) for s in plan["steps"]])
    moved["steps"][-1][f"{channels[0]}_kpa"] += 1.0           # the alias alone edited
    reply = client.post("/runs", json={"plan": moved}, headers=AUTH)
    assert reply.status_code == 422
    assert f"steps[{len(plan['steps']) - 1}].{channels[0]}_kpa" in reply.text
    assert "disagrees with pressures_kpa" in reply.text
    unknown = dict(plan, steps=[dict(s) for s in plan["steps"]])
    unknown["steps"][0] = {**unknown["steps"][0],
                           "pressures_kpa": {**unknown["steps"][0]["pressures_kpa"], "x9": 1.0}}
    reply = client.post("/runs", json={"plan": unknown}, headers=AUTH)
    assert reply.status_code == 422 and "'x9' is not a channel" in reply.text
    text = dict(plan, steps=[dict(s) for s in plan["steps"]])
    text["steps"][0] = {**text["steps"][0],
                        "pressures_kpa": {**text["steps"][0]["pressures_kpa"], channels[0]: "1"}}
    reply = client.post("/runs", json={"plan": text}, headers=AUTH)
    assert reply.status_code == 422
    assert f"steps.0.pressures_kpa.{channels[0]} = '1' must be a number" in reply.text


def test_tips_are_the_models_batched_and_an_unnamed_channel_is_vented(client):
    arm = load_arm(LEGACY_ARM)
    bend, rot1, rot2 = arm.channel_names
    setpoints = [{bend: 100.0, rot1: 60.0}, {bend: 50.0, rot2: 120.0, rot1: 0.0}, {}]
    reply = client.post("/tips", json={"pressures_kpa": setpoints, "load_g": 6})
    assert reply.status_code == 200, reply.text
    body = reply.json()
    assert body["arm"] == arm.name and body["model_hash"] == load_model().hash
    expected = RodModel(arm).tip_positions(
        np.array([arm.vector(s, fill=0.0) for s in setpoints]), 6.0)
    assert np.allclose(body["tips_m"], expected, atol=1e-6)
    assert np.allclose(body["tips_m"][2][:2], 0.0, atol=1e-9)     # vented: straight down


@pytest.mark.parametrize("setpoints, where, words", [
    ([{"bend": 10.0}, {"bend": 172.37}], ["body", "pressures_kpa", 1], "bend_kpa"),
    ([{"rot1": 5.0, "rot2": 5.0}], ["body", "pressures_kpa", 0], "are exclusive"),
    ([{"bend": 1.0}, {"bend": 1.0, "twist": 3.0}], ["body", "pressures_kpa", 1, "twist"],
     "not a channel of arm br2"),
    ([{"bend": -1.0}], ["body", "pressures_kpa", 0, "bend"], "greater than or equal to 0"),
    ([{"bend": True}], ["body", "pressures_kpa", 0, "bend"], "valid number"),
    ([], ["body", "pressures_kpa"], "at least 1"),
])
def test_tips_refuse_a_bad_setpoint_naming_it(client, setpoints, where, words):
    reply = client.post("/tips", json={"pressures_kpa": setpoints})
    assert reply.status_code == 422, reply.text
    error = reply.json()["detail"][0]
    assert error["loc"] == where and words in error["msg"], error


def test_tips_refuse_too_many_points_and_a_load_past_the_limit(client):
    many = client.post("/tips", json={"pressures_kpa": [{}] * (MAX_TIPS + 1)})
    assert many.status_code == 422 and f"at most {MAX_TIPS}" in many.text
    heavy = client.post("/tips", json={"pressures_kpa": [{}], "load_g": 51})
    assert heavy.status_code == 422 and heavy.json()["detail"][0]["loc"] == ["body", "load_g"]


def test_tips_of_another_arms_model_use_its_channels(two_client):
    arm = load_arm(TWO)
    setpoint = {"prox_bend": 120.0, "dist_bend": 80.0, "dist_rot1": 60.0}
    reply = two_client.post("/tips", json={"pressures_kpa": [setpoint], "model": "two"})
    assert reply.status_code == 200, reply.text
    assert reply.json()["arm"] == TWO
    expected = RodModel(arm).tip_positions(arm.vector(setpoint, fill=0.0))
    assert np.allclose(reply.json()["tips_m"], expected, atol=1e-6)
    refused = two_client.post("/tips", json={"pressures_kpa": [{"bend": 1.0}], "model": "two"})
    assert refused.status_code == 422 and f"not a channel of arm {TWO}" in refused.text
    both = two_client.post("/tips", json={"pressures_kpa": [{"dist_rot1": 1.0, "dist_rot2": 1.0}],
                                          "model": "two"})
    assert both.status_code == 422 and "dist_rot1_kpa and dist_rot2_kpa" in both.text


def test_get_arm_of_another_model_describes_that_models_arm(two_client):
    in_use = two_client.get("/arm").json()
    assert in_use["name"] == LEGACY_ARM
    body = two_client.get("/arm?model=two").json()
    arm = load_arm(TWO)
    assert body["name"] == TWO and body["hash"] == arm.structure_hash
    assert [c["name"] for c in body["channels"]] == list(arm.channel_names)
    assert [s["length_m"] for s in body["segments"]] == pytest.approx(
        [arm.leaves[f"{s.name}.length_m"] for s in arm.segments])
    missing = two_client.get("/arm?model=nosuch")
    assert missing.status_code == 422 and "model" in missing.text


def test_the_backbone_of_another_arms_model_takes_its_channels_and_refuses_the_rest(two_client):
    """GET /backbone takes a ``<channel>_kpa`` field per channel of the model's arm (the web
    UI draws any arm with it); another arm's field, a value past the limit, an exclusive
    group's two members and a field of no kind are refused naming the field."""
    arm = load_arm(TWO)
    setpoint = {"prox_bend": 120.0, "dist_bend": 80.0, "dist_rot1": 60.0}
    query = "&".join(f"{c}_kpa={v}" for c, v in setpoint.items())
    reply = two_client.get(f"/backbone?{query}&model=two")
    assert reply.status_code == 200, reply.text
    expected = RodModel(arm).tip_positions(arm.vector(setpoint, fill=0.0))
    assert np.allclose(reply.json()["points_m"][-1], expected, atol=1e-5)
    limit = arm.channels[arm.index("dist_bend")].limit_kpa

    def field_of(path):
        refused = two_client.get(path)
        assert refused.status_code == 422, (path, refused.text)
        return refused.json()["detail"][0]["loc"][-1], refused.text

    where, text = field_of("/backbone?bend_kpa=10&model=two")
    assert where == "bend_kpa" and f"not a channel of arm {TWO}" in text
    where, text = field_of(f"/backbone?dist_bend_kpa={limit + 1}&model=two")
    assert where == "dist_bend_kpa" and str(limit) in text
    where, _ = field_of("/backbone?dist_rot1_kpa=1&dist_rot2_kpa=1&model=two")
    assert where in ("dist_rot1_kpa", "dist_rot2_kpa")
    where, _ = field_of("/backbone?prox_bend_kpa=ten&model=two")
    assert where == "prox_bend_kpa"
    where, _ = field_of("/backbone?prox_bend=10&model=two")        # not a pressure field
    assert where == "prox_bend"
    bent = two_client.get("/backbone?bend_kpa=100&rot1_kpa=60").json()["points_m"]   # the BR²'s
    assert np.linalg.norm(np.asarray(bent[-1])[:2]) > 0.01


@pytest.mark.slow
def test_a_plan_of_the_two_segment_arm_is_continuous_and_by_its_channels(two_client):
    arm = load_arm(TWO)
    setpoint = {"prox_bend": 120.0, "prox_rot2": 40.0, "dist_bend": 80.0, "dist_rot1": 60.0}
    target = RodModel(arm).tip_positions(arm.vector(setpoint, fill=0.0))[0].tolist()
    refused = two_client.post("/plan", json={"waypoints": [target], "model": "two",
                                             "method": "policy"})
    assert refused.status_code == 422 and "use method continuous" in refused.text
    assert refused.json()["detail"][0]["loc"] == ["body", "method"]
    reply = two_client.post("/plan", json={"waypoints": [target], "model": "two",
                                           "method": "continuous", "tolerance_m": 0.001})
    assert reply.status_code == 200, reply.text
    plan = reply.json()
    assert plan["method"] == "continuous" and plan["meta"] == {"planner": "continuous"}
    assert plan["waypoints"][0]["on_target"] and plan["warnings"] == []
    for step in plan["steps"]:
        assert list(step["pressures_kpa"]) == list(arm.channel_names)
        assert step["dist_rot1_kpa"] == step["pressures_kpa"]["dist_rot1"]
        arm.check_pressures(arm.vector(step["pressures_kpa"]))


def third_arm_text() -> str:
    """A third arm, only a file: the two-segment arm renamed (lower and upper modules), its
    upper module shorter and stiffer, its bending FREEs weaker and limited lower."""
    text = (Path(__file__).resolve().parents[2] / "arms" / f"{TWO}.toml").read_text()
    for old, new in (("prox_", "lower_"), ("dist_", "upper_"), ('"proximal', '"lower'),
                     ('"distal', '"upper'), (f'name = "{TWO}"', 'name = "third"')):
        text = text.replace(old, new)
    head, upper = text.split('name = "upper"', 1)
    upper = upper.replace("length_m = 0.31", "length_m = 0.22", 1).replace(
        "bend_stiffness_nm2 = 0.015", "bend_stiffness_nm2 = 0.02", 1)
    text = head + 'name = "upper"' + upper
    return text.replace("strain_at_ref = 7.7", "strain_at_ref = 6.5").replace(
        "limit_kpa = 172.36", "limit_kpa = 150.0")


@pytest.mark.slow
def test_a_third_arm_written_only_as_a_file_plans_and_solves_through_rest(tmp_path,
                                                                          monkeypatch):
    arms = tmp_path / "arms"
    arms.mkdir()
    (arms / "third.toml").write_text(third_arm_text())
    monkeypatch.setenv("BR2LAB_ARM_DIR", str(arms))
    arm = load_arm("third")
    assert arm.channel_names[0] == "lower_bend" and arm.limits_kpa[0] == 150.0
    data = tmp_path / "data"
    save_model(dataclasses.replace(nominal_model_file(arm), name="third"),
               data / "models" / "third.json")
    with make_client(data) as client:
        setpoint = {"lower_bend": 140.0, "lower_rot1": 50.0, "upper_bend": 90.0,
                    "upper_rot2": 70.0}
        reply = client.post("/tips", json={"pressures_kpa": [setpoint], "model": "third"})
        assert reply.status_code == 200, reply.text
        tip = reply.json()["tips_m"][0]
        assert np.allclose(tip, RodModel(arm).tip_positions(arm.vector(setpoint, fill=0.0))[0],
                           atol=1e-6)
        over = client.post("/tips", json={"pressures_kpa": [{"upper_bend": 151.0}],
                                          "model": "third"})
        assert over.status_code == 422 and "upper_bend_kpa" in over.text and "150" in over.text
        plan = client.post("/plan", json={"waypoints": [tip], "model": "third",
                                          "method": "continuous", "tolerance_m": 0.001}).json()
        assert plan["waypoints"][0]["on_target"], plan
        assert set(plan["steps"][-1]["pressures_kpa"]) == set(arm.channel_names)
        arm.check_pressures([arm.vector(s["pressures_kpa"]) for s in plan["steps"]])
        assert all(s["upper_bend_kpa"] <= 150.0 for s in plan["steps"])


@pytest.mark.slow
def test_a_third_arm_written_only_as_a_file_runs_open_loop_on_the_simulated_rig(
        tmp_path, monkeypatch):
    arms = tmp_path / "arms"
    arms.mkdir()
    (arms / "third.toml").write_text(third_arm_text())
    monkeypatch.setenv("BR2LAB_ARM_DIR", str(arms))
    arm = load_arm("third")
    target = _target(arm, {"lower_bend": 140.0, "lower_rot1": 50.0, "upper_bend": 90.0,
                           "upper_rot2": 70.0})
    rig = fast_rig(tmp_path, "fast", settle_s=1.0)       # a rig file naming no channel
    with make_client(tmp_path / "data", arm=str(arms / "third.toml"), rig_path=str(rig)) \
            as client:
        assert client.get("/arm").json()["name"] == "third"
        assert client.get("/health").json()["limits_kpa"]["upper_bend"] == 150.0
        reply = client.post("/runs", json={"waypoints": [target], "load_g": 0,
                                           "tolerance_m": 0.001}, headers=AUTH)
        assert reply.status_code == 202, reply.text
        run = wait_state(client, reply.json()["id"], ("done", "failed"))
        assert run["state"] == "done", run["reason"]
        report = client.get(f"/runs/{run['id']}/report").json()
        assert list(report["waypoints"][0]["pressures_kpa"]) == list(arm.channel_names)
        assert report["summary"]["measured_error_mean_cm"] < 0.2


def _target(arm, setpoint) -> list[float]:
    return RodModel(arm).tip_positions(arm.vector(setpoint, fill=0.0))[0].tolist()


@pytest.mark.slow
@pytest.mark.parametrize("rig", ["fast", "sim-two-segment"])
def test_the_two_segment_arm_runs_open_loop_on_the_simulated_rig(tmp_path, rig):
    """On the shipped rig file of the arm, and on a rig file that names no channel (it drives
    the arm in use) whose twins settle at once: there the tips are the model's. On the shipped
    rig the twins' hysteresis and accuracy leave ~0.7 cm (the simulated digitizer of an arm
    without a lattice solves the rod at each reading, ~0.1 s: the executor reads it once more
    past the settle window rather than average a tip from before the regulators settled; it
    took 10 cm before)."""
    if rig == "fast":
        rig = str(fast_rig(tmp_path, "fast", settle_s=1.0))
    arm = load_arm(TWO)
    channels = list(arm.channel_names)
    targets = [_target(arm, {"prox_bend": 120.0, "prox_rot2": 40.0, "dist_bend": 80.0,
                             "dist_rot1": 60.0}),
               _target(arm, {"prox_bend": 60.0, "prox_rot1": 90.0, "dist_rot2": 50.0})]
    with make_client(tmp_path, arm=TWO, rig_path=rig) as client:
        assert list(client.get("/health").json()["limits_kpa"]) == channels
        plan = client.post("/plan", json={"waypoints": targets, "tolerance_m": 0.001}).json()
        assert plan["method"] == "continuous", plan      # no lattice: the default method
        line = client.get("/backbone", params={"dist_bend_kpa": 80, "prox_rot1_kpa": 30})
        assert line.status_code == 200, line.text
        assert list(line.json()["kpa"]) == channels and line.json()["kpa"]["dist_bend"] == 80
        refused = client.get("/backbone", params={"bend_kpa": 80})
        assert refused.status_code == 422 and "bend_kpa" in refused.text and TWO in refused.text
        both = client.get("/backbone", params={"dist_rot1_kpa": 5, "dist_rot2_kpa": 5})
        assert both.status_code == 422 and "dist_rot1_kpa and dist_rot2_kpa" in both.text
        reply = client.post("/runs", json={"waypoints": targets, "load_g": 0,
                                           "tolerance_m": 0.001}, headers=AUTH)
        assert reply.status_code == 202, reply.text
        run = wait_state(client, reply.json()["id"], ("done", "failed"))
        assert run["state"] == "done", run["reason"]
        export = client.get(f"/runs/{run['id']}/export").json()     # stored per channel
        setpoints = export["setpoints"]
        assert setpoints and all(list(sp["pressures_kpa"]) == channels for sp in setpoints)
        for sp in setpoints:                 # every setpoint within the arm's limits and groups
            arm.check_pressures(arm.vector(sp["pressures_kpa"]))
        report = client.get(f"/runs/{run['id']}/report").json()
        assert [list(w["pressures_kpa"]) for w in report["waypoints"]] == [channels] * 2
        assert report["summary"]["n_measured"] == 2
        if "fast" in rig:                     # the twin is the model: on target within noise
            assert report["summary"]["measured_error_mean_cm"] < 0.2
        else:                                 # the twins' hysteresis and accuracy: ~0.7 cm
            assert report["summary"]["measured_error_mean_cm"] < 1.5, report["summary"]
        csv = client.get(f"/runs/{run['id']}/report", params={"format": "csv"}).text
        header = next(line for line in csv.splitlines() if not line.startswith("#"))
        assert [f"{c}_kpa" for c in channels] == [h for h in header.split(",")
                                                   if h.endswith("_kpa")]
        # a plan handed in on an arm without a lattice runs, scored as the continuous planner
        handed = client.post("/runs", json={"plan": plan, "settle_s": FAST}, headers=AUTH)
        assert handed.status_code == 202, handed.text
        again = wait_state(client, handed.json()["id"], ("done", "failed"))
        assert again["state"] == "done", again["reason"]
        assert [w["predicted_error_m"] for w in again["plan"]["waypoints"]] == \
            pytest.approx([w["predicted_error_m"] for w in plan["waypoints"]], abs=1e-6)
        # and a handed-in step that pressurises both of a module's rotating FREEs is refused
        both = {**plan, "steps": [dict(s) for s in plan["steps"]]}
        last = both["steps"][-1]
        last["pressures_kpa"] = {**last["pressures_kpa"], "dist_rot1": 10.0, "dist_rot2": 10.0}
        for c in ("dist_rot1", "dist_rot2"):
            last[f"{c}_kpa"] = 10.0
        refused = client.post("/runs", json={"plan": both, "settle_s": FAST}, headers=AUTH)
        assert refused.status_code == 422 and "dist_rot1_kpa and dist_rot2_kpa" in refused.text
