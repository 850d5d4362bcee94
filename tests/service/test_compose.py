"""docker-compose.yml and the Dockerfile, checked without a Docker engine: the compose file parses,
every command it names exists and accepts its arguments, every file it points at is there."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SERVICES = COMPOSE["services"]


def in_repo(container_path: str) -> Path:
    assert container_path.startswith("/app/"), container_path
    return ROOT / container_path.removeprefix("/app/")


def test_compose_shape():
    assert {"bridge", "service", "service-myrio"} <= set(SERVICES)
    assert SERVICES["service-myrio"]["profiles"] == ["myrio"]
    declared = set(COMPOSE.get("volumes") or {})
    for name, svc in SERVICES.items():
        assert svc["build"] == ".", name
        for dep in svc.get("depends_on", {}):
            assert dep in SERVICES, (name, dep)
        for volume in svc.get("volumes", []):
            assert volume.split(":")[0] in declared, (name, volume)
        check = svc["healthcheck"]["test"]
        assert check[:3] == ["CMD", "python", "-c"]
        compile(check[3], f"{name} healthcheck", "exec")


@pytest.mark.parametrize("name", ["service", "service-myrio"])
def test_service_command_parses_and_its_rig_file_loads(name):
    from br2lab.cli import build_parser
    from br2lab.rig.rigfile import load_rig

    command = SERVICES[name]["command"]
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert command[0] in scripts
    args = build_parser().parse_args(command[1:])
    assert args.command == "serve"
    rig = load_rig(in_repo(args.rig))
    port = str(args.port)
    assert any(p.endswith(f":{port}") for p in SERVICES[name]["ports"])
    assert f":{port}/health" in SERVICES[name]["healthcheck"]["test"][3]
    if name == "service":
        bridge = SERVICES["bridge"]
        assert rig.transport.kind == "zmq"
        host, bridge_port = re.match(r"tcp://([^:]+):(\d+)$", rig.transport.endpoint).groups()
        assert host == "bridge" and bridge_port in bridge["expose"]
        assert "bridge" in SERVICES[name]["depends_on"]


def test_bridge_command_is_the_bridge_program_with_valid_arguments():
    bridge = SERVICES["bridge"]
    command = bridge["command"]
    assert command[:3] == ["python", "-m", "br2bridge"]
    assert in_repo(bridge["working_dir"]) == ROOT / "hardware"
    assert in_repo(bridge["environment"]["PYTHONPATH"]) == ROOT / "hardware"
    from br2bridge.__main__ import build_parser  # installed from hardware/br2bridge

    args = build_parser().parse_args(command[3:])
    assert args.backend == "sim"
    port = bridge["expose"][0]
    assert args.zmq.endswith(f":{port}") and f", {port})" in bridge["healthcheck"]["test"][3]


def test_dockerfile_copies_what_exists_and_pins_cpu_torch():
    text = (ROOT / "Dockerfile").read_text()
    for source in re.findall(r"^COPY (.+) \S+$", text, flags=re.MULTILINE):
        for path in source.split():
            assert (ROOT / path).exists(), f"Dockerfile copies {path}, which is missing"
    assert re.search(r"pip install torch==[\d.]+ --index-url \S+/cpu", text)
    assert re.search(r'^CMD \["br2lab", "serve"', text, flags=re.MULTILINE)
