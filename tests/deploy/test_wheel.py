"""The wheel is the application: built from the checkout, installed alone into a fresh venv,
``br2lab serve`` works from any folder, plans, runs and serves the UI (issue 19, item 1)."""

from __future__ import annotations

import json
import zipfile

import httpx
import pytest

import br2lab
from br2lab.resources import SHIPPED
from br2lab.service.process import free_port
from tests.deploy.envs import (
    INSTALL_TIMEOUT_S,
    REPO,
    build_wheel,
    clean_env,
    copy_files,
    plan_and_run,
    run,
    source_files,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(INSTALL_TIMEOUT_S + 900)]


def shipped_files(folder: str) -> list[str]:
    """What a shipped folder of the checkout holds for users (not its README, not bytecode)."""
    root = REPO / folder
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*")
                  if p.is_file() and p.suffix not in (".md", ".pyc")
                  and "__pycache__" not in p.parts)


def wheel_files(wheel) -> set[str]:
    """Every file of a wheel with its hash (its RECORD, less the RECORD's own line)."""
    with zipfile.ZipFile(wheel) as archive:
        record = next(n for n in archive.namelist() if n.endswith(".dist-info/RECORD"))
        return {line.rsplit(",", 1)[0] for line in archive.read(record).decode().splitlines()
                if line and not line.startswith(record)}


def test_the_checkout_s_wheel_is_the_one_installed(installed, tmp_path):
    source = tmp_path / "source"
    copy_files(source_files(), REPO, source)
    wheel = build_wheel(source, tmp_path / "dist")
    assert wheel.name == installed.wheel.name
    assert wheel_files(wheel) == wheel_files(installed.wheel)


def test_the_wheel_holds_every_package_and_every_shipped_file(installed):
    names = set(zipfile.ZipFile(installed.wheel).namelist())
    packages = sorted(p.relative_to(REPO).as_posix() for p in (REPO / "br2lab").rglob("*.py")
                      if "__pycache__" not in p.parts)
    missing = [p for p in packages if p not in names]
    assert not missing, missing
    assert "br2lab/service/routers/__init__.py" in names     # the hand list left it out
    for folder in SHIPPED:
        files = shipped_files(folder)
        assert files, folder
        missing = [f for f in files if f"br2lab/{folder}/{f}" not in names]
        assert not missing, (folder, missing)
    bridge = sorted(p.relative_to(REPO / "hardware").as_posix()
                    for p in (REPO / "hardware" / "br2bridge").rglob("*")
                    if p.is_file() and "__pycache__" not in p.parts)
    assert "br2bridge/init/br2bridge.sysv" in bridge
    missing = [name for name in bridge if name not in names]
    assert not missing, missing
    tops = {name.split("/")[0] for name in names}
    assert tops == {"br2lab", "br2bridge", installed.wheel.name.split("-py3")[0] + ".dist-info"}


def test_serve_from_the_wheel_in_any_folder_plans_runs_and_serves_the_ui(installed, processes,
                                                                          tmp_path):
    home, elsewhere = tmp_path / "home", tmp_path / "elsewhere"
    home.mkdir()
    elsewhere.mkdir()
    env = clean_env(home)
    where = run([installed.exe("python"), "-c", "import br2lab; print(br2lab.__file__)"],
                env=env, cwd=elsewhere).stdout.strip()
    assert where.startswith(str(installed.root)), where     # not the checkout's
    version = run([installed.exe("br2lab"), "--version"], env=env, cwd=elsewhere).stdout
    assert version.strip() == f"br2lab {br2lab.__version__}"
    assert run([installed.exe("br2bridge"), "--version"], env=env, cwd=elsewhere).stdout.strip()

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    serve = processes([installed.exe("br2lab"), "serve", "--port", port], env=env,
                      cwd=elsewhere, log=tmp_path / "serve.log")
    serve.wait_http(url + "/health")
    data = home / ".local" / "share" / "br2lab"            # the data folder where it is today
    token = (data / "token").read_text().strip()
    health = httpx.get(url + "/health").json()
    assert health["version"] == br2lab.__version__ and health["model"] == "nominal"
    policies = {card["name"] for card in httpx.get(url + "/policies").json()}
    assert {"improved", "paper"} <= policies

    ended = plan_and_run(url, token)
    assert ended["state"] == "done", ended.get("reason")
    assert (data / "runs.sqlite3").is_file()
    exported = httpx.get(f"{url}/runs/{ended['id']}/export").json()
    assert exported["br2lab"] == br2lab.__version__ and exported["setpoints"]

    index = httpx.get(url + "/")
    assert index.status_code == 200 and "text/html" in index.headers["content-type"]
    assert 'src="js/app.js"' in index.text
    script = httpx.get(url + "/js/app.js")
    assert script.status_code == 200 and "javascript" in script.headers["content-type"]
    assert script.text == (REPO / "web" / "js" / "app.js").read_text()
    assert httpx.get(url + "/__init__.py").status_code == 404     # the package's, not the UI's
    assert json.loads(httpx.get(url + "/openapi.json").text)["info"]["version"] == \
        br2lab.__version__


def test_the_bridge_wheel_beside_br2lab_in_one_venv_is_the_same_bridge(installed, bridge_wheel,
                                                                      tmp_path):
    """br2lab's wheel carries br2bridge (the simulated rig runs its core); the bridge's own
    wheel installed beside it replaces those files with the same ones."""
    env, python = clean_env(tmp_path), installed.exe("python")
    here = {"env": env, "cwd": tmp_path}            # not the checkout, whose br2lab is not this
    run([python, "-m", "pip", "install", "-q", bridge_wheel], **here)
    run([python, "-m", "pip", "check"], **here)
    shown = run([python, "-c", "import br2bridge, br2lab.rig.regulator, br2lab; "
                 "print(br2bridge.__version__, br2lab.__version__)"], **here).stdout
    assert shown.split() == [br2lab.__version__] * 2
    bridge = run([installed.exe("br2bridge"), "--version"], **here).stdout
    assert bridge.strip() == f"br2bridge {br2lab.__version__}"
