"""docker-compose.yml without a Docker engine (issue 19, item 2): valid against the Compose
Specification's schema (the copy check-jsonschema ships), every command it names parses, and
its two services (the simulated bridge and the service) started as it says, as plain
processes from the image's install, with its network's addresses on loopback, run a run."""

from __future__ import annotations

import re
import subprocess
import sys

import httpx
import pytest
import yaml

from br2lab.service.process import free_port
from tests.deploy.envs import INSTALL_TIMEOUT_S, REPO, plan_and_run, run
from tests.deploy.image import host_path, image_env, in_image

COMPOSE_FILE = REPO / "docker-compose.yml"
COMPOSE = yaml.safe_load(COMPOSE_FILE.read_text())
SERVICES = COMPOSE["services"]


def check_against_the_specification(path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "check_jsonschema", "--builtin-schema",
                           "vendor.compose-spec", str(path)], capture_output=True, text=True)


def test_the_compose_file_follows_the_compose_specification():
    checked = check_against_the_specification(COMPOSE_FILE)
    assert checked.returncode == 0, checked.stdout + checked.stderr


@pytest.mark.parametrize("edit, named", [
    (lambda c: c["services"]["service"].update(comand=["br2lab"]), "comand"),
    (lambda c: c["services"]["service"].update(ports="127.0.0.1:8000:8000"), "ports"),
    (lambda c: c["services"]["service"]["depends_on"]["bridge"].update(
        condition="service_up"), "condition"),
])
def test_a_compose_file_off_the_specification_is_refused(tmp_path, edit, named):
    compose = yaml.safe_load(COMPOSE_FILE.read_text())
    edit(compose)
    path = tmp_path / "docker-compose.yml"
    path.write_text(yaml.safe_dump(compose))
    checked = check_against_the_specification(path)
    assert checked.returncode != 0 and named in checked.stdout + checked.stderr


def test_every_command_parses_and_names_what_exists():
    from br2bridge.__main__ import build_parser as bridge_parser
    from br2lab.cli import build_parser
    from br2lab.rig.rigfile import load_rig

    assert set(SERVICES) == {"bridge", "service", "service-myrio"}
    assert SERVICES["service-myrio"]["profiles"] == ["myrio"]
    for name, svc in SERVICES.items():
        assert svc["build"] == ".", name
        assert all(p.startswith("127.0.0.1:") for p in svc.get("ports", [])), name
        for volume in svc.get("volumes", []):
            source = volume.split(":")[0]
            assert source in COMPOSE["volumes"] or (REPO / source).is_file(), (name, volume)
    bridge = bridge_parser().parse_args(SERVICES["bridge"]["command"][1:])
    assert SERVICES["bridge"]["command"][0] == "br2bridge" and bridge.backend == "sim"
    assert bridge.zmq.endswith(":" + SERVICES["bridge"]["expose"][0])
    for name, rig_name in (("service", "compose-sim"), ("service-myrio", None)):
        args = build_parser().parse_args(SERVICES[name]["command"][1:])
        assert args.command == "serve"
        if rig_name:
            assert args.rig == rig_name
            rig = load_rig(args.rig)
            assert rig.transport.endpoint == f"tcp://bridge:{SERVICES['bridge']['expose'][0]}"
        else:
            mounts = dict(v.split(":")[1::-1] for v in SERVICES[name]["volumes"] if "./" in v)
            assert load_rig(REPO / mounts[args.rig]).transport.kind == "zmq"


def _interpolate(value: str, variables: dict[str, str]) -> str:
    """Compose's ${NAME:-default}."""
    return re.sub(r"\$\{(\w+):-([^}]*)\}", lambda m: variables.get(m[1]) or m[2], value)


@pytest.mark.slow
@pytest.mark.timeout(INSTALL_TIMEOUT_S + 900)
def test_the_compose_stack_as_plain_processes_runs_a_run(image, processes, tmp_path):
    token = "compose-token"
    bridge_port, service_port = free_port(), free_port()
    ports = {SERVICES["bridge"]["expose"][0]: str(bridge_port)}
    volumes = {name: tmp_path / "volumes" / name for name in COMPOSE["volumes"]}

    def start(name: str, port_map: dict[str, str]):
        svc = SERVICES[name]
        mounts = {}
        for volume in svc.get("volumes", []):
            source, target = volume.split(":")[:2]
            volumes[source].mkdir(parents=True, exist_ok=True)
            mounts[target] = volumes[source]
        extra = {k: _interpolate(str(v), {"BR2LAB_TOKEN": token})
                 for k, v in (svc.get("environment") or {}).items()}
        env = image_env(image, extra, mounts)
        args = in_image(image, svc["command"], port_map, mounts)
        if "--rig" in args:     # the compose network's name for the bridge is loopback here
            i = args.index("--rig") + 1
            rig_file = run([image.bin / "python", "-c", "from br2lab.resources import RIGS_DIR; "
                            "print(RIGS_DIR)"], env=env, cwd=tmp_path).stdout.strip() + \
                f"/{args[i]}.toml"
            mapped = tmp_path / f"{args[i]}.toml"
            text = open(rig_file).read()
            assert "tcp://bridge:5555" in text
            mapped.write_text(text.replace("tcp://bridge:5555", f"tcp://127.0.0.1:{bridge_port}"))
            args[i] = str(mapped)
        proc = processes(args, env=env, cwd=host_path(image, image.workdir),
                         log=tmp_path / f"{name}.log")
        test = svc.get("healthcheck", {}).get("test") or ["CMD", *image.healthcheck]
        assert test[0] == "CMD"
        check = in_image(image, test[1:], port_map, mounts)
        proc.wait_for(lambda: subprocess.run(check, env=env, capture_output=True).returncode == 0,
                      f"{name} healthy")
        return mounts

    assert SERVICES["service"]["depends_on"]["bridge"]["condition"] == "service_healthy"
    start("bridge", ports)
    mounts = start("service", {**ports, "8000": str(service_port)})
    url = f"http://127.0.0.1:{service_port}"
    health = httpx.get(url + "/health").json()
    assert health["rig"] == "compose-sim" and health["rig_connected"], health
    ended = plan_and_run(url, token)
    assert ended["state"] == "done", ended.get("reason")
    assert ended["n_setpoints"] > 0
    assert (mounts["/data"] / "runs.sqlite3").is_file()          # in the named volume
