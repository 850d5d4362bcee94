"""The data folder's ``models/`` read safely (issue 18, item 4): ``GET /models`` (no token
needed) opened every file there in the service's interpreter: a FIFO hung it (and then, its
reading slots held, /runs and reports went 503 after 20 s), a 44 MB junk file with 4 clients
polling pushed the e-stop's p99 to 2.9 s. Now a model file is a regular file of bounded size
(no FIFO, device, link or folder), parsed once until it changes, in a reading worker; what
is refused is left out of ``GET /models`` and ``GET /models/{name}`` says why. And a file
whose fields have the wrong types (HTML in a residual's step: the UI's stored XSS) is one of
those refused."""

from __future__ import annotations

import json
import os
import time

import httpx
import pytest

from br2lab.physics.modelfile import nominal_model_file
from br2lab.service.process import ServiceProcess
from br2lab.service.schemas import PAPER_WAYPOINTS
from tests.service.svc import CEILING_S, TOKEN, make_client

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


def bytes_read(pid: int) -> int:
    """What a process has read so far (``rchar`` of /proc/<pid>/io: every read(2), of files,
    pipes and sockets)."""
    with open(f"/proc/{pid}/io") as f:
        return int(next(line for line in f if line.startswith("rchar:")).split()[1])


def reading_workers(pid: int, store) -> list[int]:
    """The children of ``pid`` that hold the run store open: the reading workers, their
    imports done (they open the store last)."""
    out = []
    for entry in os.listdir("/proc"):
        try:
            with open(f"/proc/{entry}/stat") as f:
                if int(f.read().rsplit(")", 1)[1].split()[1]) != pid:
                    continue
            fds = os.listdir(f"/proc/{entry}/fd")
            if any(os.readlink(f"/proc/{entry}/fd/{fd}") == str(store) for fd in fds):
                out.append(int(entry))
        except (OSError, ValueError, IndexError):
            continue
    return out


JUNK_BYTES = 1_500_000
"""A junk model file under the 2 MiB cap: read and parsed whole before it is refused."""


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_served_service_opens_no_model_file_itself_and_reads_each_once(tmp_path):
    """Under ``br2lab serve`` (reading workers), what is dropped into models/ is read in a
    worker, never in the service's interpreter: the service's own read(2) bytes stay far
    below the files' while its workers' grow by them, and only the first GET /models after a
    change reads them (a FIFO and a 44 MB file are refused without a hang)."""
    models = tmp_path / "data" / "models"
    models.mkdir(parents=True)
    with ServiceProcess(tmp_path / "data", token=TOKEN) as server:
        def listed() -> list[str]:
            reply = httpx.get(server.url + "/models", timeout=CEILING_S)
            assert reply.status_code == 200, reply.text
            return [m["name"] for m in reply.json()]

        assert listed() == ["nominal"]
        service, deadline = server.proc.pid, time.monotonic() + CEILING_S
        while len(workers := reading_workers(service, tmp_path / "data" / "runs.sqlite3")) < 2:
            assert time.monotonic() < deadline, f"reading workers: {workers}"
            time.sleep(0.1)
        (models / "junk.json").write_text('{"format": "br2lab-model/1", "name": "junk", '
                                          '"description": "' + "x" * JUNK_BYTES + '"}')
        os.mkfifo(models / "fifo.json")
        with open(models / "huge.json", "wb") as f:
            f.truncate(44 << 20)
        (models / "good.json").write_text(model("good"))
        before = bytes_read(service), sum(bytes_read(w) for w in workers)
        assert listed() == ["good", "nominal"]
        after = bytes_read(service), sum(bytes_read(w) for w in workers)
        assert after[1] - before[1] > JUNK_BYTES            # the workers read the junk
        assert after[0] - before[0] < JUNK_BYTES // 10, after[0] - before[0]
        for _ in range(3):                                  # kept: nothing is read again
            assert listed() == ["good", "nominal"]
        again = bytes_read(service), sum(bytes_read(w) for w in workers)
        assert again[1] - after[1] < JUNK_BYTES // 10, again[1] - after[1]
        reply = httpx.get(server.url + "/models/junk", timeout=CEILING_S)
        assert reply.status_code == 404 and "description" in reply.json()["detail"]
