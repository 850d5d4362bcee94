"""Typed readings (a manual digitizer): each is of the step the run waits at, and one far from
the tip the model predicts there, or at the base, is refused with the distance and the likely
unit slip unless confirmed. Each of these was accepted before, and became the waypoint's
measurement: a tip of [0, 0, 0], centimetres typed with the unit mm, a reading of a step
measured already (averaged in: that waypoint's error became 18.9 cm), ``"step": true``."""

from __future__ import annotations

import time

import numpy as np
import pytest

from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import AUTH, make_client, wait_state

MANUAL = 'name = "manual-sim"\n[digitizer]\nkind = "manual"\n[run]\nsettle_s = 0.0\n'


@pytest.fixture(scope="module")
def manual(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("readings")
    rig = tmp / "manual.toml"
    rig.write_text(MANUAL)
    with make_client(tmp, rig_path=str(rig)) as client:
        yield client


@pytest.fixture(autouse=True)
def _no_run_left_waiting(request):
    """A test that failed half-way leaves no run waiting for the next one's readings."""
    yield
    if "manual" in request.fixturenames:
        client = request.getfixturevalue("manual")
        executor = client.get("/rig").json()["executor"] or {}
        if executor.get("run_id") and executor.get("state") in ("running", "paused"):
            stop(client, executor["run_id"])


def start(client, path="/runs", **body) -> int:
    body = ({"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0, "method": "exact",
             "settle_s": 0.0} | body) if path == "/runs" else body
    reply = client.post(path, json=body, headers=AUTH)
    assert reply.status_code == 202, reply.text
    return reply.json()["id"]


def awaited(client, run_id: int, after: int = -1, timeout_s: float = 60.0) -> dict:
    """The reading the run waits for (a step after ``after``), once it asks."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        executor = client.get("/rig").json()["executor"] or {}
        waiting = executor.get("awaiting_sample")
        if executor.get("run_id") == run_id and waiting and waiting["step"] > after:
            return waiting
        time.sleep(0.01)
    raise AssertionError(f"run {run_id} never asked for a reading after step {after}")


def send(client, run_id: int, tip, step: int, **body):
    return client.post(f"/runs/{run_id}/samples", json={"tip": list(tip), "step": step} | body,
                       headers=AUTH)


def predicted_m(client, run_id: int, step: int) -> np.ndarray:
    """The model's tip at the step's commanded pressures (GET /backbone's last point)."""
    run = client.get(f"/runs/{run_id}").json()
    sp = next(s for s in client.get(f"/runs/{run_id}/export").json()["setpoints"]
              if s["step"] == step)
    path = client.get("/backbone", params={k: sp[k] for k in ("bend_kpa", "rot1_kpa",
                                                              "rot2_kpa")}
                      | {"load_g": run["load_g"]}).json()["points_m"]
    return np.array(path[-1])


def refusal(reply) -> str:
    assert reply.status_code == 422, reply.text
    (detail,) = reply.json()["detail"]
    assert detail["loc"] == ["body", "tip"] and detail["type"] == "implausible_reading"
    return detail["msg"]


def stop(client, run_id: int) -> None:
    client.post(f"/runs/{run_id}/abort", headers=AUTH)
    wait_state(client, run_id, ("aborted", "failed", "done"))


def test_a_reading_at_the_base_is_refused_unless_confirmed(manual):
    run_id = start(manual)
    step = awaited(manual, run_id)["step"]
    msg = refusal(send(manual, run_id, [0, 0, 0], step))
    assert "is 0.0 cm from the base, where no tip of the arm can be" in msg
    assert f"from the tip model 'nominal' predicts at step {step + 1}'s pressures" in msg
    assert "send it again with confirm: true" in msg
    assert manual.get(f"/runs/{run_id}").json()["n_samples"] == 0      # nothing kept
    assert awaited(manual, run_id)["step"] == step                      # still asking
    ok = send(manual, run_id, [0, 0, 0], step, confirm=True)            # the operator's word
    assert ok.status_code == 201, ok.text
    assert wait_state(manual, run_id, ("done", "failed"))["state"] == "done"


def test_centimetres_typed_with_the_unit_mm_are_refused_naming_the_slip(manual):
    run_id = start(manual)
    step = awaited(manual, run_id)["step"]
    tip_cm = (100 * predicted_m(manual, run_id, step) + [0.4, -0.3, 0.2]).tolist()
    msg = refusal(send(manual, run_id, tip_cm, step, unit="mm"))
    assert "it reads 0.1× as far from the base as that: typed in cm with the unit mm?" in msg
    assert "(in cm it is 0.5 cm from it)" in msg and "more than the rig's 5 cm" in msg
    ok = send(manual, run_id, tip_cm, step, unit="cm")
    assert ok.status_code == 201, ok.text
    assert ok.json()["tip_m"] == pytest.approx([v / 100 for v in tip_cm])
    assert wait_state(manual, run_id, ("done", "failed"))["state"] == "done"


def test_a_reading_far_from_the_prediction_says_how_far(manual):
    run_id = start(manual)
    step = awaited(manual, run_id)["step"]
    tip = predicted_m(manual, run_id, step)
    msg = refusal(send(manual, run_id, tip + [0.0, 0.08, 0.0], step))
    assert "is 8.0 cm from the tip model 'nominal' predicts" in msg
    assert ": more than the rig's 5 cm (digitizer.far_reading_m)" in msg
    assert "typed in" not in msg                         # no unit makes it near
    ok = send(manual, run_id, tip + [0.0, 0.04, 0.0], step)          # 4 cm: a real arm's miss
    assert ok.status_code == 201, ok.text
    assert wait_state(manual, run_id, ("done", "failed"))["state"] == "done"


def test_a_reading_names_the_step_awaited_and_no_other(manual):
    run_id = start(manual, waypoints=PAPER_WAYPOINTS[:2])
    first = awaited(manual, run_id)
    tip = predicted_m(manual, run_id, first["step"])
    assert send(manual, run_id, tip, first["step"]).status_code == 201
    second = awaited(manual, run_id, after=first["step"])
    again = send(manual, run_id, tip, first["step"])                 # sent twice, or late
    assert again.status_code == 409, again.text
    assert (f"waits for the reading of step {second['step'] + 1} (\"step\": {second['step']}, "
            f"waypoint 2); \"step\": {first['step']} is an earlier step") in again.json()["detail"]
    ahead = send(manual, run_id, tip, second["step"] + 1)
    assert ahead.status_code == 409 and "a later step, not reached yet" in ahead.json()["detail"]
    later = predicted_m(manual, run_id, second["step"])
    assert send(manual, run_id, later, second["step"]).status_code == 201
    assert wait_state(manual, run_id, ("done", "failed"))["state"] == "done"
    report = manual.get(f"/runs/{run_id}/report").json()
    assert [row["n_samples"] for row in report["waypoints"]] == [1, 1]
    assert report["waypoints"][0]["measured_tip_cm"] == pytest.approx(100 * tip, abs=1e-3)


@pytest.mark.parametrize("body, where", [
    ({"tip": [0.07, -0.01, -0.3], "step": True}, "step"),
    ({"tip": [0.07, -0.01, -0.3], "step": 0.0}, "step"),
    ({"tip": [0.07, -0.01, -0.3], "step": "0"}, "step"),
    ({"tip": [0.07, -0.01, -0.3]}, "step"),
    ({"tip": [True, -0.01, -0.3], "step": 0}, "tip"),
    ({"tip": ["0.07", -0.01, -0.3], "step": 0}, "tip"),
    ({"tip": [0.07, -0.01, -0.3], "step": 0, "confirm": 1}, "confirm"),
])
def test_a_reading_is_of_json_numbers_and_names_its_step(manual, body, where):
    """``"step": true`` was step 1: booleans (and strings, and 0.0 for an integer) are refused
    by the schema, before the run is looked at."""
    reply = manual.post("/runs/1/samples", json=body, headers=AUTH)
    assert reply.status_code == 422, reply.text
    assert reply.json()["detail"][0]["loc"][:2] == ["body", where]


def test_a_calibration_reading_is_checked_against_the_model_at_the_commanded_pressures(manual):
    """A calibration plans no tips: what it should read is the model's tip at the pressures it
    commands, at the session's load."""
    run_id = start(manual, "/calibrations", load_g=0, points=6, settle_s=0.0)
    step = awaited(manual, run_id)["step"]
    model_tip = predicted_m(manual, run_id, step)
    msg = refusal(send(manual, run_id, model_tip + [0.07, 0.0, 0.0], step))
    assert f"7.0 cm from the tip model 'nominal' predicts at step {step + 1}'s pressures" in msg
    assert send(manual, run_id, model_tip + [0.01, 0.0, 0.0], step).status_code == 201
    stop(manual, run_id)


def test_a_load_estimate_reading_may_lie_anywhere_the_loads_sag_it(manual):
    """A load estimate measures the load: a tip sagged by any load the model takes is near
    what it predicts, one off that range is not."""
    run_id = start(manual, "/load-estimates", points=2, settle_s=0.0)
    step = awaited(manual, run_id)["step"]
    sp = next(s for s in manual.get(f"/runs/{run_id}/export").json()["setpoints"]
              if s["step"] == step)
    kpa = {k: sp[k] for k in ("bend_kpa", "rot1_kpa", "rot2_kpa")}
    heavy = np.array(manual.get("/backbone", params=kpa | {"load_g": 40}).json()["points_m"][-1])
    light = np.array(manual.get("/backbone", params=kpa | {"load_g": 0}).json()["points_m"][-1])
    assert np.linalg.norm(heavy - light) > 0.05             # farther than far_reading_m apart
    msg = refusal(send(manual, run_id, heavy + [0.0, 0.1, 0.0], step))
    assert "under any load from 0 to 50 g" in msg
    assert send(manual, run_id, heavy, step).status_code == 201
    stop(manual, run_id)


def test_the_far_reading_distance_is_the_rig_files(tmp_path):
    rig = tmp_path / "manual.toml"
    rig.write_text(MANUAL.replace('kind = "manual"\n', 'kind = "manual"\nfar_reading_m = 0.02\n'))
    with make_client(tmp_path, rig_path=str(rig)) as client:
        run_id = start(client)
        step = awaited(client, run_id)["step"]
        tip = predicted_m(client, run_id, step)
        msg = refusal(send(client, run_id, tip + [0.03, 0.0, 0.0], step))
        assert "is 3.0 cm from" in msg and "more than the rig's 2 cm" in msg
        assert send(client, run_id, tip + [0.015, 0.0, 0.0], step).status_code == 201
        assert wait_state(client, run_id, ("done", "failed"))["state"] == "done"


def test_millimetres_typed_with_the_unit_cm_are_refused_naming_the_slip(manual):
    """Issue 22: mm typed into the cm form (3 m from the base) was refused "wrong unit?" with
    no word of which: the refusal names the unit that puts it within reach."""
    run_id = start(manual)
    step = awaited(manual, run_id)["step"]
    tip_mm = (1000 * predicted_m(manual, run_id, step)).tolist()
    reply = manual.post(f"/runs/{run_id}/samples", json={"tip": tip_mm, "step": step,
                                                         "unit": "cm"}, headers=AUTH)
    assert reply.status_code == 422, reply.text
    (detail,) = reply.json()["detail"]
    assert detail["loc"] == ["body", "tip"]
    assert "typed in mm with the unit cm? in mm it is 0." in detail["msg"], detail["msg"]
    assert manual.get(f"/runs/{run_id}").json()["n_samples"] == 0      # nothing kept
    ok = send(manual, run_id, tip_mm, step, unit="mm")
    assert ok.status_code == 201, ok.text
    assert wait_state(manual, run_id, ("done", "failed"))["state"] == "done"
