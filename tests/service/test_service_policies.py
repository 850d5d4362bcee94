"""Policies by name only (issue 18, item 3): an adopted plan (``POST /runs {plan}``) could name
its policy by an absolute or ``../`` path (202: a feedback run loaded weights from any
folder); a missing path's 422 told whether a file exists; an altered policy's showed the
server's path and the weights' SHA-256. Now a policy is a name of the service's policy folder
everywhere (plans, adopted plans, feedback, the planner, ``load_policy``), refused before any
file is looked at, and no refusal shows a path or the hash of a file the caller named."""

from __future__ import annotations

import hashlib
import os
import shutil

import pytest

from br2lab.control.planner import PlanError, Planner
from br2lab.control.policy import (
    UnknownPolicyError,
    list_policies,
    load_policy,
    policy_dir,
    read_card,
)
from br2lab.physics.modelfile import load_model
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import AUTH, FAST, make_client

HTML = "<img src=x onerror=alert(1)>"


def a_plan(client, policy="paper") -> dict:
    reply = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:2], "method": "policy",
                                       "policy": policy})
    assert reply.status_code == 200, reply.text
    return reply.json()


def paths(tmp_path) -> list[str]:
    """Policies named by a path: the shipped one, a copy elsewhere, a folder without a card,
    one that does not exist, relative ones."""
    copy = tmp_path / "elsewhere" / "paper"
    shutil.copytree(policy_dir() / "paper", copy)
    (tmp_path / "empty").mkdir()
    return [str(policy_dir() / "paper"), str(copy), str(tmp_path / "empty"),
            str(tmp_path / "missing"), "../policies/paper", "paper/../improved", "/etc",
            "~root", ".hidden", HTML]


@pytest.mark.parametrize("feedback", [None, {"method": "policy"}])
def test_an_adopted_plan_names_its_policy_never_a_path(client, tmp_path, feedback):
    plan = a_plan(client)
    known = ", ".join(card["name"] for card in client.get("/policies").json())
    said = set()
    for policy in paths(tmp_path) + ["lab-policy", 7]:
        body = {"plan": plan | {"policy": policy}, "settle_s": FAST}
        if feedback:
            body["feedback"] = feedback
        reply = client.post("/runs", json=body, headers=AUTH)
        assert reply.status_code == 422, (policy, reply.text)
        detail = reply.json()["detail"][0]
        assert detail["loc"] == ["body", "plan", "policy"], detail
        msg = detail["msg"]
        assert msg.endswith(f"this service knows {known}"), msg
        shown = msg.replace("GET /policies", "")
        assert "/" not in shown and "<" not in shown and str(tmp_path) not in msg, msg
        if policy == "lab-policy":                       # a name: said unknown, by name
            assert msg.startswith("unknown policy 'lab-policy'"), msg
        else:
            said.add(msg)
    # the same words for every path, whether it exists, holds a policy or not: nothing told
    assert len(said) == 1 and "never a path" in said.pop()
    assert client.get("/runs").json() == []
    reply = client.post("/runs", json={"plan": plan, "settle_s": FAST}, headers=AUTH)
    assert reply.status_code == 202, reply.text


def test_the_planner_adopts_a_policys_name_only_and_takes_its_cards_hash(client, tmp_path):
    """The planner checks it too (a plan can reach it without the service: a script), and
    the adopted plan's policy_hash is the named policy's card's, not what the client said."""
    plan = a_plan(client)
    planner = Planner(load_model().model)
    for policy in paths(tmp_path):
        with pytest.raises(PlanError) as info:
            planner.adopt(plan | {"policy": policy})
        assert info.value.field == "plan" and "policy" in info.value.message
        assert str(tmp_path) not in info.value.message.replace(policy, "")
    adopted = planner.adopt(plan | {"policy_hash": HTML})
    assert adopted.policy_hash == read_card("paper")[1]["weights_sha256"]


def test_load_policy_takes_a_name_and_reads_nothing_for_a_path(tmp_path):
    model = load_model().model
    for policy in paths(tmp_path):
        with pytest.raises(UnknownPolicyError, match="is not a policy's name|is not known"):
            load_policy(policy, model=model)


@pytest.fixture
def altered(tmp_path, monkeypatch):
    """A policy folder whose ``improved`` (the default) has weights its card does not
    describe."""
    folder = tmp_path / "lab-policies"
    for name in ("improved", "paper"):
        shutil.copytree(policy_dir() / name, folder / name)
    weights = folder / "improved" / "weights.pt"
    weights.write_bytes(weights.read_bytes() + b"\0")
    monkeypatch.setenv("BR2LAB_POLICY_DIR", str(folder))
    return folder, hashlib.sha256(weights.read_bytes()).hexdigest()


def test_an_altered_policy_is_refused_without_its_path_or_its_weights_hash(tmp_path, altered):
    folder, digest = altered
    with make_client(tmp_path / "data") as client:
        replies = [client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1],
                                              "policy": "improved"}),
                   client.post("/runs", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                              "method": "exact",         # feedback: the default
                                              "feedback": {"method": "policy"},
                                              "settle_s": FAST}, headers=AUTH)]
        for reply in replies:
            assert reply.status_code == 422, reply.text
            assert "weights are not the ones its card describes" in reply.text
            assert digest not in reply.text and digest[:12] not in reply.text
            assert str(folder) not in reply.text and "weights.pt" not in reply.text
        assert client.get("/runs").json() == []


@pytest.mark.timeout(120)
def test_the_policy_folder_lists_real_policies_only_and_never_hangs(tmp_path, monkeypatch):
    """GET /policies (no token) read every */card.json with a plain open: a FIFO hung it. Now
    a policy is a folder of its own (not a link) with a policy's name and a regular card of
    bounded size; the rest is left out."""
    folder = tmp_path / "lab-policies"
    shutil.copytree(policy_dir() / "improved", folder / "improved")
    shutil.copytree(policy_dir() / "paper", tmp_path / "elsewhere" / "paper")
    (folder / "paper").symlink_to(tmp_path / "elsewhere" / "paper")
    for name in ("fifo", "huge", "bad name", ".hidden", HTML.replace("/", "")):
        (folder / name).mkdir()
        shutil.copy(policy_dir() / "improved" / "weights.pt", folder / name)
    for name in ("bad name", ".hidden", HTML.replace("/", "")):
        shutil.copy(policy_dir() / "improved" / "card.json", folder / name)
    os.mkfifo(folder / "fifo" / "card.json")
    with open(folder / "huge" / "card.json", "wb") as f:
        f.truncate(50 << 20)
    monkeypatch.setenv("BR2LAB_POLICY_DIR", str(folder))
    assert [card["name"] for card in list_policies()] == ["improved"]
    with make_client(tmp_path / "data") as client:
        reply = client.get("/policies")
        assert reply.status_code == 200 and [c["name"] for c in reply.json()] == ["improved"]
        reply = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "policy": "paper"})
        assert reply.status_code == 422 and "unknown policy 'paper'" in reply.text


def test_a_card_is_read_once_until_it_changes(tmp_path, monkeypatch):
    import br2lab.control.policy as policy_module

    folder = tmp_path / "lab-policies"
    shutil.copytree(policy_dir() / "improved", folder / "improved")
    reads = []
    read = policy_module.read_regular_file
    monkeypatch.setattr(policy_module, "read_regular_file",
                        lambda path, **kw: reads.append(os.path.basename(path)) or read(path, **kw))
    for _ in range(3):
        assert [c["name"] for c in list_policies(folder)] == ["improved"]
    assert reads == ["card.json"]
    card = folder / "improved" / "card.json"
    card.write_text(card.read_text().replace('"preset"', '"preset" ', 1))
    list_policies(folder)
    assert reads == ["card.json", "card.json"]
