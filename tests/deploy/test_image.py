"""The image starts (issue 19, item 2), tested without a Docker engine: the files its COPY
lines take from the build context (as ``.dockerignore`` cuts it), its build stage's wheel, its
runtime stage's install into a fresh venv, then its CMD with its environment, its HEALTHCHECK,
and a plan (``tests/deploy/image.py`` carries the Dockerfile out)."""

from __future__ import annotations

import subprocess
import tomllib
import zipfile

import httpx
import pytest

import br2lab
from br2lab.service.process import free_port
from tests.deploy.envs import INSTALL_TIMEOUT_S, REPO, WAYPOINT
from tests.deploy.image import build, context_files, image_env, in_image, stages

slow = pytest.mark.slow
ceiling = pytest.mark.timeout(INSTALL_TIMEOUT_S + 900)   # pip, not a speed check


def test_the_build_context_is_the_sources_without_what_a_working_tree_adds():
    files = context_files()
    assert {"Dockerfile", "pyproject.toml", "README.md", "models/nominal.json"} <= files
    junk = [f for f in files if f.startswith((".venv/", ".git/", "build/", "tests/"))
            or "__pycache__" in f or ".egg-info/" in f or f.endswith(".pyc")]
    assert not junk, junk[:10]


def test_the_dockerfile_builds_from_the_wheel_and_runs_unprivileged():
    build_stage, runtime = stages()
    copied = {c.value[0] for c in build_stage.all("COPY")}
    assert "models" in copied                    # the image that could not find 'nominal'
    assert "arms" in copied                      # nor the arm its model names
    assert [c.value for c in runtime.all("COPY")] == []      # the runtime takes the wheel only
    assert runtime.last("USER").value[0] not in ("root", "0")
    assert runtime.env()["BR2LAB_DATA_DIR"] in runtime.last("VOLUME").value
    cmd = list(runtime.last("CMD").value)
    port = cmd[cmd.index("--port") + 1]
    assert port in runtime.last("EXPOSE").value
    assert f":{port}/health" in runtime.last("HEALTHCHECK").value[-1]
    python = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["requires-python"]
    assert build_stage.base == runtime.base == "python:3.11-slim" and python == ">=3.11"


@pytest.mark.parametrize("line, message", [
    ("RUN pip install -e .", "not known to tests/deploy"),
    ("COPY tests tests", "tests is not in the build context"),
])
def test_a_dockerfile_the_test_does_not_know_fails_it(tmp_path, monkeypatch, line, message):
    text = (REPO / "Dockerfile").read_text().replace("RUN pip wheel", f"{line}\nRUN pip wheel")
    (tmp_path / "Dockerfile").write_text(text)
    import tests.deploy.image as image_module
    real = image_module.stages
    monkeypatch.setattr(image_module, "stages", lambda: real(tmp_path / "Dockerfile"))
    with pytest.raises(AssertionError, match=message):
        build(tmp_path / "root")


@slow
@ceiling
def test_the_image_copies_the_sources_of_its_wheel(image):
    names = set(zipfile.ZipFile(image.wheel).namelist())
    assert "br2lab/models/nominal.json" in names and "br2lab/web/index.html" in names
    assert "br2lab/service/routers/__init__.py" in names
    assert {"br2lab/arms/br2.toml", "br2lab/arms/br2-two-segment.toml"} <= names
    assert not [f for f in image.copied if f.startswith(("tests/", "bench/", "docs/"))]


@slow
@ceiling
def test_the_image_starts_with_its_command_and_environment_and_plans(image, processes,
                                                                     tmp_path):
    port = free_port()
    ports = {"8000": str(port)}
    env = image_env(image)
    health = in_image(image, image.healthcheck, ports)
    assert subprocess.run(health, env=env, capture_output=True).returncode != 0   # not yet up
    serve = processes(in_image(image, image.cmd, ports), env=env,
                      cwd=image.image.path(image.workdir), log=tmp_path / "serve.log")
    serve.wait_for(lambda: subprocess.run(health, env=env, capture_output=True).returncode == 0,
                   "a passing HEALTHCHECK")
    url = f"http://127.0.0.1:{port}"
    assert httpx.get(url + "/health").json()["version"] == br2lab.__version__
    plan = httpx.post(url + "/plan", json={"waypoints": [WAYPOINT], "load_g": 6}, timeout=60)
    assert plan.status_code == 200, plan.text
    assert plan.json()["waypoints"][0]["reachable"]
    data = image.image.path(image.env["BR2LAB_DATA_DIR"])      # the volume
    assert (data / "runs.sqlite3").is_file() and (data / "token").is_file()
    assert any(image.image.path(image.env["BR2LAB_CACHE_DIR"]).rglob("*"))   # tip tables
    assert httpx.get(url + "/").status_code == 200
