"""The data folder's ``models/`` read safely (issue 18, item 4): ``GET /models`` (no token
needed) opened every file there in the service's interpreter: a FIFO hung it (and then, its
reading slots held, /runs and reports went 503 after 20 s), a 44 MB junk file with 4 clients
polling pushed the e-stop's p99 to 2.9 s. Now a model file is a regular file of bounded size
(no FIFO, device, link or folder), parsed once until it changes, in a planning worker; what
is refused is left out of ``GET /models`` and ``GET /models/{name}`` says why. And a file
whose fields have the wrong types (HTML in a residual's step: the UI's stored XSS) is one of
those refused."""

from __future__ import annotations

import json
import os

import pytest

from br2lab.physics.modelfile import nominal_model_file
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import make_client

HTML = '<img src=x onerror="fetch(\'/estop\', {method: \'POST\'})">'


def model(name: str, **changes) -> str:
    return json.dumps(nominal_model_file().to_dict() | {"name": name} | changes)


@pytest.fixture
def folder(tmp_path):
    models = tmp_path / "data" / "models"
    models.mkdir(parents=True)
    (models / "good.json").write_text(model("good"))
    return models


def hostile(folder, tmp_path) -> dict[str, str]:
    """Each thing that may be dropped into models/, with what GET /models/{name} must say."""
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "outside.json").write_text(model("outside"))
    os.mkfifo(folder / "fifo.json")
    (folder / "zero.json").symlink_to("/dev/zero")
    (folder / "outside.json").symlink_to(tmp_path / "elsewhere" / "outside.json")
    (folder / "x.json").mkdir()
    with open(folder / "huge.json", "wb") as f:
        f.truncate(50 << 20)
    (folder / "xss.json").write_text(model("xss", fit={"residuals": [{"run": 1, "step": HTML}]}))
    return {"fifo": "not a regular file (a FIFO)", "zero": "a symbolic link",
            "outside": "a symbolic link", "x": "not a regular file (a directory)",
            "huge": "larger than", "xss": "fit.residuals.0.step: input should be a valid "
                                            "integer"}


@pytest.mark.timeout(120)
def test_what_is_not_a_model_file_is_left_out_and_said_why_never_a_hang(folder, tmp_path):
    why = hostile(folder, tmp_path)
    with make_client(tmp_path / "data") as client:
        for _ in range(3):
            reply = client.get("/models")
            assert reply.status_code == 200, reply.text
            assert [m["name"] for m in reply.json()] == ["good", "nominal"]
        for name, words in why.items():
            reply = client.get(f"/models/{name}")
            assert reply.status_code == 404, (name, reply.text)
            detail = reply.json()["detail"]
            assert f"<data>/models/{name}.json" in detail and words in detail, (name, detail)
            assert str(tmp_path) not in detail
            reply = client.post("/plan", json={"waypoints": PAPER_WAYPOINTS[:1], "load_g": 0,
                                               "method": "exact", "model": name})
            assert reply.status_code == 422 and words in reply.text, (name, reply.text)
        assert client.get("/runs").status_code == 200        # no reading slot held
        assert client.get("/models/good").status_code == 200


def test_a_model_file_is_parsed_once_until_it_changes_and_not_in_this_interpreter(
        folder, tmp_path):
    with make_client(tmp_path / "data") as client:
        planning = client.app.state.lab.planning
        calls = []
        call = planning._call
        planning._call = lambda fn, *args, **kw: calls.append((fn.__name__, args)) or call(
            fn, *args, **kw)
        for _ in range(3):
            assert [m["name"] for m in client.get("/models").json()] == ["good", "nominal"]
        assert calls == []                             # read at start, kept since
        (folder / "next.json").write_text(model("next"))
        (folder / "good.json").write_text(model("good", description="replaced"))
        assert [m["name"] for m in client.get("/models").json()] == ["good", "next", "nominal"]
        assert client.get("/models/good").json()["description"] == "replaced"
        assert [name for name, _ in calls] == ["_read_model_files"]
        assert sorted(os.path.basename(p) for p, _ in calls[0][1][0]) == ["good.json",
                                                                           "next.json"]
