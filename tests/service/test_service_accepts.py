"""What the service accepts, in-process: only what the API says (no hidden parameters, policy
names not paths, errors without the server's folders, every reply documented), local Host
names only, no cross-site POSTs, a body limit, a step limit on plans handed in."""

from __future__ import annotations

import json
import time

import pytest

from br2lab.control.policy import policy_dir
from br2lab.service.schemas import PAPER_WAYPOINTS
from br2lab.service.settings import Limits
from tests.service.svc import AUTH, FAST, make_client, wait_state


def start_run(client, **body):
    body = {"waypoints": PAPER_WAYPOINTS, "load_g": 0, "method": "exact", "settle_s": FAST} | body
    reply = client.post("/runs", json=body, headers=AUTH)
    assert reply.status_code == 202, reply.text
    return reply.json()["id"]


# -- only what the API says ------------------------------------------------------------------

@pytest.mark.parametrize("action", ["estop", "wait", "%0B", "abort", "pause", "_run"])
def test_control_routes_take_no_hidden_action(client, action):
    run_id = start_run(client, settle_s=0.05)
    lab = client.app.state.lab
    t0 = time.monotonic()
    reply = client.post(f"/runs/{run_id}/pause?_action={action}", headers=AUTH)
    assert reply.status_code == 422, reply.text
    assert reply.json()["detail"][0]["loc"] == ["query", "_action"]
    assert time.monotonic() - t0 < 10                  # ?_action=wait blocked for the run
    assert lab.executor.state != "faulted" and lab.estop_reason is None
    assert not [e for e in lab.store.events() if e.kind == "fault"]
    assert wait_state(client, run_id, ("done", "failed"))["state"] == "done"


@pytest.mark.parametrize("path", ["/health?x=1", "/runs?limit=5&debug=1", "/rig?verbose=true",
                                  "/workspace?load_g=0&load=5", "/policies?name=paper"])
def test_every_route_refuses_query_parameters_it_does_not_take(client, path):
    reply = client.get(path)
    assert reply.status_code == 422, reply.text
    assert reply.json()["detail"][0]["loc"][0] == "query"


def test_declared_query_parameters_still_work(client):
    assert client.get("/runs?limit=5&offset=0").status_code == 200
    assert client.get("/workspace?load_g=6").json()["load_g"] == 6.0


@pytest.mark.parametrize("policy", ["../policies/improved", "/etc", str(policy_dir() / "paper"),
                                    "improved/../paper", "~root", ".hidden"])
def test_a_policy_is_a_name_never_a_path(client, policy):
    reply = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "policy": policy})
    assert reply.status_code == 422, reply.text
    detail = reply.json()["detail"][0]
    assert detail["loc"] == ["body", "policy"]
    assert detail["type"] == "string_pattern_mismatch"        # refused as a name, unread


def test_an_unknown_policy_is_named_with_the_known_ones_and_no_folder(client):
    reply = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "policy": "nope"})
    assert reply.status_code == 422
    msg = reply.json()["detail"][0]["msg"]
    names = ", ".join(card["name"] for card in client.get("/policies").json())
    assert msg == f"unknown policy 'nope'; this service knows {names}"
    assert str(policy_dir()) not in msg and "/" not in msg


def test_error_messages_never_show_the_servers_folders(tmp_path):
    from pathlib import Path

    import br2lab

    rig = tmp_path / "serial.toml"
    rig.write_text(f'name = "serial"\n[transport]\nkind = "serial"\nport = "{tmp_path}/tty"\n'
                   'request_timeout_s = 0.05\nretries = 0\n[digitizer]\nkind = "none"\n')
    folders = [str(tmp_path), str(policy_dir()), str(Path(br2lab.__file__).parents[1])]
    with make_client(tmp_path, rig_path=str(rig)) as client:
        replies = [client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                              "method": "exact"}, headers=AUTH),
                   client.post("/estop", json={"reason": "x"}),
                   client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                              "policy": "../x"}),
                   client.post("/rig/clear", json={"latch": None}, headers=AUTH),
                   client.get("/rig")]
        assert [r.status_code for r in replies] == [503, 200, 422, 503, 200]
        assert replies[-1].json()["error"]
        assert replies[1].json()["error"]                 # the serial port is not there
        for reply in replies:
            for folder in folders:
                assert folder not in reply.text, (folder, reply.text)


def test_every_route_documents_its_error_replies(client):
    schema = client.get("/openapi.json").json()
    for path, ops in schema["paths"].items():
        for method, op in ops.items():
            documented = set(op["responses"])
            expected = {"400", "422"}
            if method == "post":
                expected |= {"403", "413"}
            if path == "/estop":                  # it takes any body and query: only these
                assert set(op["responses"]) == {"200", "400", "403"}, op["responses"]
                continue
            if any("HTTPBearer" in s or "APIKeyHeader" in s for s in
                   (k for req in op.get("security", []) for k in req)):
                expected |= {"401"}
            if "{run_id}" in path or "{item_id}" in path:
                expected |= {"404"}
            if path not in ("/estop",):
                expected |= {"503"}
            if method in ("post", "delete") and path.startswith((
                    "/runs", "/rig", "/calibrations", "/load-estimates", "/models", "/queue")):
                expected |= {"401", "409"}
            missing = expected - documented
            assert not missing, (method, path, missing)
    secured = {p for p, ops in schema["paths"].items() for op in ops.values()
               if op.get("security")}
    assert secured == {"/runs", "/runs/{run_id}/abort", "/runs/{run_id}/pause", "/calibrations",
                       "/load-estimates", "/models",
                       "/runs/{run_id}/resume", "/runs/{run_id}/samples", "/rig/clear",
                       "/queue", "/queue/items/{item_id}", "/queue/items/{item_id}/move",
                       "/queue/start", "/queue/stop", "/queue/continue"}


# -- local means local -------------------------------------------------------------------------

@pytest.mark.parametrize("host", ["evil.example", "127.0.0.1.nip.io", "attacker:8000", "",
                                  "localhost.evil.example"])
def test_only_local_host_names_are_answered(client, host):
    for method, path in (("GET", "/runs"), ("POST", "/plan"), ("POST", "/estop"),
                         ("GET", "/")):
        reply = client.request(method, path, headers={"Host": host},
                               json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0})
        assert reply.status_code == 400, (host, path, reply.text)
    assert client.get("/rig").json()["state"] == "SAFE"              # the e-stop did nothing


@pytest.mark.parametrize("host", ["127.0.0.1:8000", "localhost", "LOCALHOST:1", "[::1]:8000"])
def test_local_host_names_are_answered(client, host):
    assert client.get("/health", headers={"Host": host}).status_code == 200


def test_allowed_hosts_add_names(tmp_path):
    with make_client(tmp_path, allowed_hosts=("lab-pc.local",)) as client:
        assert client.get("/health", headers={"Host": "lab-pc.local:8000"}).status_code == 200
        assert client.get("/health", headers={"Host": "other.local"}).status_code == 400


@pytest.mark.parametrize("origin", ["http://evil.example", "null", "http://localhost.evil:80",
                                    "http://127.0.0.1:80.evil.example", "file://"])
def test_a_post_from_another_site_is_refused(client, origin):
    for path, body in (("/estop", {}), ("/plan", {"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0})):
        reply = client.post(path, json=body, headers={"Origin": origin})
        assert reply.status_code == 403, (path, reply.text)
    assert client.get("/rig").json()["state"] == "SAFE"


def test_a_post_from_the_services_own_page_is_taken(client):
    reply = client.post("/estop", json={}, headers={"Origin": "http://127.0.0.1:8000"})
    assert reply.status_code == 200 and reply.json()["latched"]


# -- bodies and plans --------------------------------------------------------------------------

def test_a_body_over_the_limit_is_413_naming_it(client):
    big = json.dumps({"waypoints": PAPER_WAYPOINTS, "load_g": 0, "label": "x" * (2 << 20)})
    for path, headers in (("/plan", {}), ("/runs", AUTH)):        # the e-stop vents anyway
        reply = client.post(path, content=big, headers=headers | {
            "Content-Type": "application/json"})
        assert reply.status_code == 413, (path, reply.text)
        assert str(Limits().max_body_bytes) in reply.json()["detail"]

    def trickle():                        # no Content-Length: the limit counts what arrives
        for _ in range(40):
            yield b" " * (64 << 10)
    reply = client.post("/runs", content=trickle(), headers=AUTH | {
        "Content-Type": "application/json"})
    assert reply.status_code == 413 and str(Limits().max_body_bytes) in reply.json()["detail"]
    assert client.get("/runs").json() == []


def test_a_body_without_a_length_is_refused_at_the_limit_not_past_it(client):
    """Chunked, no Content-Length: the limit's last byte is read (then the body is not JSON,
    422), one byte more is a 413, as the limit says; not at twice it, nor later."""
    limit = Limits().max_body_bytes

    def pieces(total: int):
        for start in range(0, total, 64 << 10):
            yield b" " * min(64 << 10, total - start)
    json_type = {"Content-Type": "application/json"}
    at = client.post("/plan", content=pieces(limit), headers=json_type)
    assert at.status_code == 422, at.text
    over = client.post("/plan", content=pieces(limit + 1), headers=json_type)
    assert over.status_code == 413 and str(limit) in over.json()["detail"], over.text


def test_a_plan_handed_in_with_too_many_steps_is_refused_before_any_work(client):
    plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "method": "exact"}
                       ).json()
    n = Limits().max_plan_steps + 1
    step = {"waypoint": 0, "bend_kpa": 0.0, "rot1_kpa": 0.0, "rot2_kpa": 0.0, "kind": "hold"}
    plan["steps"] = [step | {"step": i} for i in range(n)]
    body = json.dumps({"plan": plan})
    assert len(body) < Limits().max_body_bytes            # the step limit is what refuses it
    reply = client.post("/runs", content=body, headers=AUTH | {
        "Content-Type": "application/json"})
    assert reply.status_code == 422, reply.text[:300]
    detail = reply.json()["detail"][0]
    assert detail["loc"] == ["body", "plan", "steps"] and str(n - 1) in detail["msg"]
    assert client.get("/runs").json() == []


def test_a_plan_handed_in_with_too_many_waypoints_is_refused(client):
    plan = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "method": "exact"}
                       ).json()
    plan["waypoints"] = plan["waypoints"] * 1001
    reply = client.post("/runs", json={"plan": plan}, headers=AUTH)
    assert reply.status_code == 422 and "1000" in reply.json()["detail"][0]["msg"]


def test_the_service_says_its_limits(client):
    health = client.get("/health").json()
    assert health["max_body_bytes"] == Limits().max_body_bytes
    assert health["max_plan_steps"] == Limits().max_plan_steps
    assert health["max_waypoints"] == 1000


# -- typed samples and the plan's own numbers -----------------------------------------------------

def test_a_typed_sample_that_is_not_finite_is_a_422_and_loses_nothing(tmp_path):
    rig = tmp_path / "manual.toml"
    rig.write_text('name = "manual-sim"\n[digitizer]\nkind = "manual"\n[run]\nsettle_s = 0.0\n')
    with make_client(tmp_path, rig_path=str(rig)) as client:
        run_id = start_run(client, waypoints=PAPER_WAYPOINTS[:1], settle_s=0.0)
        end = time.monotonic() + 30
        while (awaiting := client.get("/rig").json()["executor"]["awaiting_sample"]) is None:
            assert time.monotonic() < end
            time.sleep(0.02)
        step = awaiting["step"]
        for text in (f'{{"tip": [NaN, 0, -0.2], "step": {step}}}',
                     f'{{"tip": [0.05, Infinity, -0.2], "step": {step}}}',
                     f'{{"tip": [0.05, 0, -Infinity], "unit": "cm", "step": {step}}}'):
            reply = client.post(f"/runs/{run_id}/samples", content=text,
                                headers=AUTH | {"Content-Type": "application/json"})
            assert reply.status_code == 422, reply.text
            assert reply.json()["detail"][0]["loc"][:2] == ["body", "tip"]
        assert client.get(f"/runs/{run_id}").json()["n_samples"] == 0
        assert client.get("/rig").json()["executor"]["awaiting_sample"] is not None
        ok = client.post(f"/runs/{run_id}/samples", json={"tip": PAPER_WAYPOINTS[0],
                                                          "step": step}, headers=AUTH)
        assert ok.status_code == 201
        assert wait_state(client, run_id, ("done", "failed"))["state"] == "done"


def test_exact_steps_is_the_length_of_the_exact_path_and_the_optimum_no_more(client):
    ws = client.get("/workspace?load_g=6").json()
    import numpy as np

    tips = np.concatenate([np.asarray(ws["rot1"]).reshape(-1, 3),
                           np.asarray(ws["rot2"]).reshape(-1, 3)])
    picks = tips[np.random.default_rng(3).integers(0, len(tips), 12)].round(5).tolist()
    plan = client.post("/plan", json={"waypoints": picks, "load_g": 6, "method": "exact"}
                       ).json()
    checked = 0
    for w in plan["waypoints"]:
        kinds = [s["kind"] for s in plan["steps"][w["first_step"]:w["first_step"] + w["n_steps"]]]
        moves = kinds.count("move")
        assert w["exact_steps"] == moves, w            # the exact path is an optimal one
        assert w["optimal_steps"] <= w["exact_steps"]   # to within 1 cm: never more
        checked += moves > 0
    assert checked >= 8
    adopted = client.app.state.lab.plan_from_dict(plan)
    for key in ("exact_steps", "optimal_steps"):
        assert [getattr(w, key) for w in adopted.waypoints] == [
            w[key] for w in plan["waypoints"]]


def test_an_app_with_an_unknown_default_policy_refuses_to_start_and_holds_nothing(tmp_path):
    from br2lab.runs.store import RunStore
    from br2lab.service.lab import Lab
    from br2lab.service.settings import Settings

    with pytest.raises(ValueError, match="policy: unknown policy 'nope'"):
        Lab(Settings(data_dir=tmp_path, token="t", policy="nope"))
    assert not (tmp_path / "runs.sqlite3").exists()
    RunStore(tmp_path / "runs.sqlite3").close()        # the data folder is not left locked
