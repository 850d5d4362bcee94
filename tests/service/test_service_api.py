"""The REST API in-process (FastAPI's test client) on the simulated rig."""

from __future__ import annotations

import numpy as np
import pytest

from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.br2 import MAX_KPA
from tests.service.svc import AUTH, FAST, TOKEN, clear, make_client, read_events, wait_state


def start_run(client, waypoints=PAPER_WAYPOINTS, **body):
    if "plan" in body:               # a plan carries its own load, method and policy
        body = {"settle_s": FAST} | body
    else:
        body = {"waypoints": waypoints, "load_g": 0, "method": "exact", "settle_s": FAST} | body
    reply = client.post("/runs", json=body, headers=AUTH)
    assert reply.status_code == 202, reply.text
    return reply.json()["id"]


def test_health_and_openapi_examples(client):
    health = client.get("/health").json()
    assert health["status"] == "ok" and health["rig_connected"]
    schema = client.get("/openapi.json").json()
    plan_body = schema["components"]["schemas"]["PlanRequest"]
    assert plan_body["examples"][0]["waypoints"] == PAPER_WAYPOINTS


def test_plan_is_a_dry_run_with_predictions(client):
    reply = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS, "method": "exact"})
    assert reply.status_code == 200, reply.text
    plan = reply.json()
    assert len(plan["waypoints"]) == 4 and plan["method"] == "exact"
    for w in plan["waypoints"]:
        assert w["reachable"] and w["predicted_error_m"] < 0.01
    assert client.get("/runs").json() == []          # nothing ran
    assert client.get("/rig").json()["armed"] is False


@pytest.mark.parametrize("body, loc", [
    ({"waypoints": []}, ["body", "waypoints"]),
    ({"waypoints": [[0.1, 0.0]]}, ["body", "waypoints", 0]),
    ({"waypoints": [[0.1, 0.0, -0.2], [0.1, 0.0, 1e300]]}, ["body", "waypoints", 1]),
    ({"waypoints": [[0.1, 0.0, -0.2]] * 1001}, ["body", "waypoints"]),
    ({"waypoints": [[0.1, 0.0, -0.2]], "load_g": 60}, ["body", "load_g"]),
    ({"waypoints": [[0.1, 0.0, -0.2]], "load_g": -1}, ["body", "load_g"]),
    ({"waypoints": [[0.1, 0.0, -0.2]], "method": "magic"}, ["body", "method"]),
    ({"waypoints": [[0.1, 0.0, -0.2]], "policy": "no-such-policy"}, ["body", "policy"]),
    ({"waypoints": "here"}, ["body", "waypoints"]),
    ({"waypoints": [[0.1, 0.0, -0.2]], "colour": "red"}, ["body", "colour"]),
])
def test_bad_plans_get_422_naming_the_field(client, body, loc):
    reply = client.post("/plan", json=body)
    assert reply.status_code == 422, reply.text
    detail = reply.json()["detail"]
    assert any(d["loc"][:len(loc)] == loc for d in detail), detail
    assert all(d["msg"] for d in detail)


@pytest.mark.parametrize("text", ['{"waypoints": [[0, 0, NaN]]}',
                                  '{"waypoints": [[0, 0, Infinity]]}', '{"waypoints": [[0,', "",
                                  "null", '[1, 2]'])
def test_malformed_json_is_a_4xx_not_a_500(client, text):
    reply = client.post("/plan", content=text, headers={"content-type": "application/json"})
    assert 400 <= reply.status_code < 500, reply.text


def test_routes_that_move_the_arm_need_the_token(client):
    run_id = start_run(client)
    wait_state(client, run_id, ("done",))
    bad = {"Authorization": "Bearer wrong"}
    calls = [("/runs", {"waypoints": PAPER_WAYPOINTS, "load_g": 0}),
             ("/rig/clear", {"latch": None}),
             (f"/runs/{run_id}/abort", None), (f"/runs/{run_id}/pause", None),
             (f"/runs/{run_id}/resume", None),
             (f"/runs/{run_id}/samples", {"tip": [0.1, 0.0, -0.2]})]
    for path, body in calls:
        for headers in ({}, bad):
            reply = client.post(path, json=body, headers=headers)
            assert reply.status_code == 401, (path, reply.text)
    assert client.get("/rig").json()["state"] == "SAFE"      # nothing refused did anything
    assert len(client.get("/runs").json()) == 1
    assert client.post("/rig/clear", json={"latch": None},
                       headers={"X-BR2Lab-Token": TOKEN}).status_code == 200


def test_run_to_completion_records_every_step(client):
    plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS, "method": "exact"}).json()
    run_id = start_run(client, label="table II")
    run = wait_state(client, run_id, ("done", "failed"))
    assert run["state"] == "done", run["reason"]
    assert run["label"] == "table II" and run["n_setpoints"] == len(plan["steps"])
    exported = client.get(f"/runs/{run_id}/export").json()
    sent = [(s["bend_kpa"], s["rot1_kpa"], s["rot2_kpa"]) for s in exported["setpoints"]]
    assert sent == [(s["bend_kpa"], s["rot1_kpa"], s["rot2_kpa"]) for s in plan["steps"]]
    assert {s["step"] for s in exported["samples"]} == set(range(len(plan["steps"])))
    rig = client.get("/rig").json()
    assert rig["state"] == "SAFE" and rig["vented"] and not rig["armed"]
    csv_text = client.get(f"/runs/{run_id}/export?format=csv").text
    rows = [line for line in csv_text.strip().splitlines() if not line.startswith("#")]
    assert len(rows) == len(plan["steps"]) + 1


def test_event_stream_carries_states_setpoints_samples_and_resumes(client):
    run_id = start_run(client)
    events = read_events(client, run_id)
    kinds = [k for _, k, _ in events]
    states = [d["state"] for _, k, d in events if k == "state"]
    assert states[0] == "pending" and states[-1] == "done" and "running" in states
    assert kinds[-1] == "end"
    n_steps = client.get(f"/runs/{run_id}").json()["n_setpoints"]
    setpoints = [d for _, k, d in events if k == "setpoint"]
    assert [d["step"] for d in setpoints] == list(range(n_steps))
    assert kinds.count("sample") == n_steps
    ids = [i for i, k, _ in events if i is not None]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    middle = ids[len(ids) // 2]
    resumed = read_events(client, run_id, after=middle)
    assert [i for i, _, _ in resumed if i is not None] == [i for i in ids if i > middle]
    with client.stream("GET", f"/runs/{run_id}/events",
                       headers={"Last-Event-ID": str(ids[-2])}) as reply:
        text = "".join(reply.iter_text())
    assert f"id: {ids[-1]}" in text and f"id: {ids[-2]}\n" not in text


def test_second_run_is_refused_while_the_first_holds_the_rig(client):
    first = start_run(client, settle_s=5.0)       # live until stopped, however slow the machine
    reply = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                                       "method": "exact"},
                        headers=AUTH)
    assert reply.status_code == 409 and str(first) in reply.json()["detail"]
    client.post(f"/runs/{first}/abort", headers=AUTH)
    run = wait_state(client, first, ("aborted",))
    assert run["reason"].startswith("aborted")
    assert len(client.get("/runs").json()) == 1


def test_pause_and_resume(client):
    run_id = start_run(client, settle_s=0.05)
    assert client.post(f"/runs/{run_id}/pause", headers=AUTH).status_code == 200
    wait_state(client, run_id, ("paused",))
    n = client.get(f"/runs/{run_id}").json()["n_setpoints"]
    __import__("time").sleep(0.3)                                      # six settle periods
    assert client.get(f"/runs/{run_id}").json()["n_setpoints"] == n    # holds while paused
    assert client.post(f"/runs/{run_id}/resume", headers=AUTH).status_code == 200
    assert wait_state(client, run_id, ("done", "failed"))["state"] == "done"
    assert client.post(f"/runs/{run_id}/pause", headers=AUTH).status_code == 409


def test_the_operators_pause_takes_a_reason_and_shows_it_apart(client):
    run_id = start_run(client, settle_s=0.05)
    too_long = client.post(f"/runs/{run_id}/pause", json={"reason": "x" * 201}, headers=AUTH)
    assert too_long.status_code == 422 and too_long.json()["detail"][0]["loc"][-1] == "reason"
    reply = client.post(f"/runs/{run_id}/pause", json={"reason": "hanging the 6 g load"},
                        headers=AUTH)
    assert reply.status_code == 200
    run = wait_state(client, run_id, ("paused",))
    assert run["reason"] == "hanging the 6 g load"
    assert client.post(f"/runs/{run_id}/resume", headers=AUTH).status_code == 200
    assert wait_state(client, run_id, ("done", "failed"))["state"] == "done"
    paused = [d["reason"] for _, k, d in read_events(client, run_id)
              if k == "state" and d["state"] == "paused"]
    assert paused == ["hanging the 6 g load"]


def test_estop_during_a_run_vents_latches_and_ends_the_run_estopped(client):
    run_id = start_run(client, settle_s=5.0)       # live until stopped, however slow the machine
    wait_state(client, run_id, ("running",))
    reply = client.post("/estop", json={"reason": "tip hit the table"})
    assert reply.status_code == 200 and reply.json()["vented"]
    run = wait_state(client, run_id, ("estopped",))
    assert "e-stop" in run["reason"] and "tip hit the table" in run["reason"]
    events = read_events(client, run_id)
    stop = next(i for i, (_, kind, _) in enumerate(events) if kind == "fault")
    assert not [k for _, k, _ in events[stop:] if k in ("setpoint", "sample")]
    assert [d["state"] for _, k, d in events[stop:] if k == "state"] == ["estopped"]
    rig = client.get("/rig").json()
    assert rig["state"] == "FAULT" and rig["vented"] and not rig["armed"]
    assert all(v == 0.0 for v in rig["applied_kpa"].values())
    blocked = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                                         "method": "exact"},
                          headers=AUTH)
    assert blocked.status_code == 409 and "fault" in blocked.json()["detail"]
    assert clear(client)["state"] == "SAFE"
    again = start_run(client)
    assert wait_state(client, again, ("done", "failed"))["state"] == "done"


def test_a_given_plan_runs_as_it_is_and_a_tampered_one_is_refused(client):
    plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:2], "method": "exact"}).json()
    bad = {**plan, "steps": [dict(s) for s in plan["steps"]]}
    bad["steps"][0]["bend_kpa"] = MAX_KPA["bend"] * 1.5
    reply = client.post("/runs", json={"plan": bad, "settle_s": FAST}, headers=AUTH)
    assert reply.status_code == 422 and reply.json()["detail"][0]["loc"] == ["body", "plan"]
    other = {**plan, "model_hash": "0" * 16}
    assert client.post("/runs", json={"plan": other}, headers=AUTH).status_code == 422
    both = client.post("/runs", json={"plan": plan, "waypoints": PAPER_WAYPOINTS},
                       headers=AUTH)
    assert both.status_code == 422
    assert client.get("/runs").json() == []
    run_id = start_run(client, plan=plan)
    assert wait_state(client, run_id, ("done", "failed"))["state"] == "done"


def test_report_numbers_recomputed_from_the_stored_samples(client):
    run_id = start_run(client, settle_s=0.3)
    wait_state(client, run_id, ("done",))
    report = client.get(f"/runs/{run_id}/report").json()
    exported = client.get(f"/runs/{run_id}/export").json()
    plan = exported["run"]["plan"]
    errors = []
    for row, w in zip(report["waypoints"], plan["waypoints"], strict=True):
        last = w["first_step"] + w["n_steps"] - 1
        tips = np.array([[s["x_m"], s["y_m"], s["z_m"]] for s in exported["samples"]
                         if s["step"] == last])
        error_cm = 100 * np.linalg.norm(tips.mean(axis=0) - np.array(w["target_m"]))
        assert row["measured_error_cm"] == pytest.approx(error_cm, abs=1e-3)
        errors.append(error_cm)
    summary = report["summary"]
    assert summary["measured_error_mean_cm"] == pytest.approx(np.mean(errors), abs=1e-3)
    assert summary["measured_error_std_cm"] == pytest.approx(np.std(errors, ddof=1), abs=1e-3)
    # the sim arm settles to within a few mm of the model's prediction
    assert summary["measured_error_mean_cm"] < 1.5
    md = client.get(f"/runs/{run_id}/report?format=md").text
    assert "| 3 |" in md and f"{summary['measured_error_mean_cm']:.2f}" in md
    text = client.get(f"/runs/{run_id}/report?format=csv").text
    meta = [line for line in text.splitlines() if line.startswith("# ")]
    rows = [line for line in text.strip().splitlines() if not line.startswith("# ")]
    assert len(rows) == 5 and rows[0].startswith("waypoint,")
    assert f"# run_id: {run_id}" in meta and "# rig: sim" in meta      # where it came from
    assert rows[1].split(",")[0] == "1"                                   # counted from 1


def test_unknown_run_is_404(client):
    assert client.get("/runs/999").status_code == 404
    assert client.get("/runs/999/report").status_code == 404
    assert client.get("/runs/999/events").status_code == 404
    assert client.post("/runs/999/abort", headers=AUTH).status_code == 404


def test_manual_digitizer_waits_for_typed_readings(tmp_path):
    rig = tmp_path / "manual.toml"
    rig.write_text('name = "manual-sim"\n[digitizer]\nkind = "manual"\n[run]\nsettle_s = 0.0\n')
    with make_client(tmp_path, rig_path=str(rig)) as client:
        run_id = start_run(client, waypoints=PAPER_WAYPOINTS[:2], settle_s=0.0)
        typed = []
        for waypoint in range(2):
            end = __import__("time").monotonic() + 30
            while (awaiting := client.get("/rig").json()["executor"]["awaiting_sample"]) is None:
                assert __import__("time").monotonic() < end, "the run never asked for a reading"
            assert awaiting["waypoint"] == waypoint
            tip_cm = [100 * v + 0.5 for v in PAPER_WAYPOINTS[waypoint]]
            bad = client.post(f"/runs/{run_id}/samples", json={"tip": [1e4, 0, 0], "unit": "m",
                                                               "step": awaiting["step"],
                                                               "confirm": True},
                              headers=AUTH)
            assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "tip"]
            ok = client.post(f"/runs/{run_id}/samples", json={"tip": tip_cm, "unit": "cm",
                                                              "step": awaiting["step"]},
                             headers=AUTH)
            assert ok.status_code == 201, ok.text
            assert ok.json()["step"] == awaiting["step"]
            typed.append(tip_cm)
        assert wait_state(client, run_id, ("done", "failed"))["state"] == "done"
        report = client.get(f"/runs/{run_id}/report").json()
        for row, tip_cm in zip(report["waypoints"], typed):
            assert row["measured_tip_cm"] == pytest.approx(tip_cm, abs=6e-4)   # to 0.01 mm
            assert row["measured_error_cm"] == pytest.approx(np.sqrt(3) * 0.5, abs=1e-3)


def test_a_rig_with_lower_limits_refuses_plans_past_them(tmp_path):
    rig = tmp_path / "low.toml"
    rig.write_text('name = "low"\n[channels.bend]\nlimit_kpa = 100.0\n[channels.rot1]\n'
                   'limit_kpa = 193.05\n[channels.rot2]\nlimit_kpa = 193.05\n')
    with make_client(tmp_path, rig_path=str(rig)) as client:
        reply = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                                           "method": "exact"},
                            headers=AUTH)
        assert reply.status_code == 422
        detail = reply.json()["detail"][0]
        assert detail["loc"] == ["body", "plan"] and "bend" in detail["msg"] and "100" in \
            detail["msg"]
        assert client.get("/runs").json() == []
        low = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "method": "exact"})
        run_id = start_run(client, plan=low.json())
        assert wait_state(client, run_id, ("done", "failed"))["state"] == "done"


def test_unregistered_digitizer_samples_fail_the_run_vented(tmp_path):
    from br2lab.rig.digitizer import SimDigitizer, TipSample

    class Unregistered(SimDigitizer):
        def read(self) -> TipSample:
            sample = super().read()
            return TipSample(**{**sample.__dict__, "frame": "digitizer"})

    with make_client(tmp_path) as client:
        lab = client.app.state.lab
        lab.executor.digitizer = Unregistered(lab.regulator, lab.model_file.model)
        run_id = start_run(client)
        run = wait_state(client, run_id, ("failed", "done"))
        assert run["state"] == "failed" and "register" in run["reason"]
        assert client.get("/rig").json()["vented"]


def test_a_runs_stream_carries_only_the_rig_events_of_its_own_time(client):
    client.post("/estop", json={"reason": "before any run"})
    clear(client)
    run_id = start_run(client)
    wait_state(client, run_id, ("done",))
    client.post("/estop", json={"reason": "after the run"})
    kinds = [k for _, k, _ in read_events(client, run_id)]
    assert "fault" not in kinds and "info" not in kinds


@pytest.mark.parametrize("path", ["/runs/99999999999999999999999", "/runs/0",
                                  "/runs/99999999999999999999999/report",
                                  "/runs/99999999999999999999999/events",
                                  "/runs?offset=99999999999999999999999", "/runs?limit=0",
                                  "/workspace?load_g=1e9"])
def test_absurd_ids_and_queries_are_4xx(client, path):
    reply = client.get(path)
    assert 400 <= reply.status_code < 500, reply.text


def test_absurd_last_event_id_is_422(client):
    run_id = start_run(client)
    for value in ("abc", "99999999999999999999999", "-5"):
        reply = client.get(f"/runs/{run_id}/events", headers={"Last-Event-ID": value})
        assert reply.status_code == 422 and reply.json()["detail"][0]["loc"][0] == "header"


def test_report_summary_counts_only_reachable_waypoints(client):
    far = [0.25, 0.0, -0.05]                     # beside the arm, out of reach
    run_id = start_run(client, waypoints=PAPER_WAYPOINTS[:2] + [far], settle_s=0.05)
    wait_state(client, run_id, ("done",))
    report = client.get(f"/runs/{run_id}/report").json()
    rows = report["waypoints"]
    assert [r["reachable"] for r in rows] == [True, True, False]
    assert rows[2]["nearest_distance_cm"] > 1.0 and rows[2]["measured_error_cm"] > 1.0
    reachable = [r["measured_error_cm"] for r in rows[:2]]
    summary = report["summary"]
    assert summary["n_reachable"] == 2 and summary["n_measured"] == 2
    assert summary["measured_error_mean_cm"] == pytest.approx(np.mean(reachable), abs=1e-3)
    assert "no (" in client.get(f"/runs/{run_id}/report?format=md").text


def _tamper(plan, **changes):
    bad = {**plan, "steps": [dict(s) for s in plan["steps"]],
           "waypoints": [dict(w) for w in plan["waypoints"]]}
    for path, value in changes.items():
        *where, key = path.split(".")
        target = bad
        for part in where:
            target = target[int(part)] if part.isdigit() else target[part]
        target[key] = value
    return bad


@pytest.mark.parametrize("changes", [
    {"steps.0.step": "zz"}, {"steps.0.waypoint": 7}, {"load_g": 1e9}, {"load_g": -5},
    {"waypoints": []}, {"method": "magic"}, {"steps.0.kind": "teleport"},
    {"waypoints.0.target_m": "abc"}, {"waypoints.0.target_m": [0.1, 0.2]},
    {"steps.1.step": 0},
    {"steps.0.pressures_kpa.rot1": 150.0, "steps.0.pressures_kpa.rot2": 150.0,
     "steps.0.rot1_kpa": 150.0, "steps.0.rot2_kpa": 150.0},
    {"steps.0.pressures_kpa.bend": float("1e300"), "steps.0.bend_kpa": float("1e300")},
    {"steps.0.pressures_kpa.bend": 300.0}, {"steps.0.bend_kpa": 50.0}, {"steps": []},
])
def test_a_malformed_given_plan_is_refused_before_anything_moves(client, changes):
    plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:2], "method": "exact"}).json()
    reply = client.post("/runs", json={"plan": _tamper(plan, **changes)}, headers=AUTH)
    assert reply.status_code == 422, reply.text
    assert reply.json()["detail"][0]["loc"][:2] == ["body", "plan"]
    assert client.get("/runs").json() == []


def test_a_given_plans_predictions_are_recomputed_not_trusted(client):
    plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:2], "method": "exact"}).json()
    forged = _tamper(plan, **{"waypoints.1.predicted_error_m": 0.0,
                              "waypoints.1.target_m": [0.1, -0.05, -0.25],
                              "waypoints.1.reachable": True,
                              "steps.0.predicted_tip_m": [9.0, 9.0, 9.0]})
    run_id = start_run(client, plan=forged)
    wait_state(client, run_id, ("done",))
    stored = client.get(f"/runs/{run_id}").json()["plan"]
    honest = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "method": "exact"}
                         ).json()
    assert stored["steps"][0]["predicted_tip_m"] == pytest.approx(
        honest["steps"][0]["predicted_tip_m"], abs=1e-6)
    tip = np.array(stored["waypoints"][1]["predicted_tip_m"])
    assert stored["waypoints"][1]["predicted_error_m"] == pytest.approx(
        np.linalg.norm(tip - [0.1, -0.05, -0.25]), abs=1e-9)
    assert stored["waypoints"][1]["predicted_error_m"] > 0.01
    assert stored["meta"]["adopted"] is True


def test_estop_on_an_unreachable_bridge_latches_and_survives_the_reconnect(tmp_path):
    from br2lab.rig.harness import BridgeProcess
    from br2lab.service.process import free_port

    port = free_port()
    rig = tmp_path / "zmq.toml"
    rig.write_text(f'name = "zmq"\n[transport]\nkind = "zmq"\nendpoint = "tcp://127.0.0.1:{port}"'
                   '\nrequest_timeout_s = 0.1\nretries = 1\n[digitizer]\nkind = "none"\n')
    with make_client(tmp_path, rig_path=str(rig)) as client:
        assert not client.get("/rig").json()["connected"]
        reply = client.post("/estop", json={"reason": "nobody home"}).json()
        assert reply["latched"] and not reply["vented"] and reply["error"]
        with BridgeProcess(zmq=f"tcp://127.0.0.1:{port}") as bridge:
            rig_state = client.get("/rig").json()
            assert rig_state["connected"] and rig_state["bridge"]["boot_id"] == bridge.boot_id
            assert rig_state["state"] == "FAULT" and rig_state["estop"] == "nobody home"
            refused = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                                 "method": "exact"}, headers=AUTH)
            assert refused.status_code == 409 and "e-stop" in refused.json()["detail"]
            assert clear(client)["state"] == "SAFE"
            run_id = start_run(client, waypoints=PAPER_WAYPOINTS[:1])
            assert wait_state(client, run_id, ("done", "failed"))["state"] == "done"


def test_backbone_ends_at_the_models_tip_and_refuses_what_the_model_refuses(client):
    reply = client.get("/backbone?bend_kpa=100&rot1_kpa=60&load_g=6")
    assert reply.status_code == 200, reply.text
    body = reply.json()
    points = np.array(body["points_m"])
    assert points.shape[1] == 3 and len(points) > 10
    assert np.allclose(points[0], 0.0, atol=1e-6)          # base first
    plan = client.post("/plan", json={"waypoints": [points[-1].tolist()], "load_g": 6,
                                      "method": "exact"}).json()
    assert plan["waypoints"][0]["predicted_error_m"] < 0.01  # the tip is where the model puts it
    straight = np.array(client.get("/backbone").json()["points_m"])
    length = np.sum(np.linalg.norm(np.diff(straight, axis=0), axis=1))
    assert 0.1 < length < 0.5 and np.allclose(straight[:, :2], 0.0, atol=1e-6)
    both = client.get("/backbone?bend_kpa=50&rot1_kpa=50&rot2_kpa=50")
    assert both.status_code == 422 and "rot2_kpa" in str(both.json()["detail"])
    high = client.get(f"/backbone?bend_kpa={MAX_KPA['bend'] + 1}")
    assert high.status_code == 422 and "bend_kpa" in str(high.json()["detail"])


def test_a_settle_time_shorter_than_the_regulators_is_run_but_said(client):
    floor = client.get("/rig").json()
    reply = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                       "method": "exact", "settle_s": 0.01}, headers=AUTH)
    assert reply.status_code == 202, reply.text
    (warning,) = reply.json()["warnings"]
    assert "settle_s 0.01 s" in warning and "0.3 s" in warning, (warning, floor)
    run_id = reply.json()["id"]
    wait_state(client, run_id, ("done",))
    assert client.get(f"/runs/{run_id}/report").json()["warnings"] == [warning]
    assert f"# warning: {warning}" in client.get(f"/runs/{run_id}/report?format=csv").text
    assert f"Warning: {warning}" in client.get(f"/runs/{run_id}/report?format=md").text
    ok = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                    "method": "exact", "settle_s": 0.3}, headers=AUTH)
    assert ok.status_code == 202 and ok.json()["warnings"] == []
    wait_state(client, ok.json()["id"], ("done",))


def test_a_policy_feedback_run_refused_as_busy_builds_nothing_first(client):
    first = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS, "load_g": 0,
                                       "method": "exact", "settle_s": 0.3}, headers=AUTH)
    assert first.status_code == 202, first.text
    busy = client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 7.3,
                                      "feedback": {"method": "policy"}}, headers=AUTH)
    assert busy.status_code == 409, busy.text
    lab = client.app.state.lab
    assert lab._feedback_policies == {}         # nothing loaded for a run refused
    client.post(f"/runs/{first.json()['id']}/abort", headers=AUTH)
    wait_state(client, first.json()["id"], ("aborted",))
