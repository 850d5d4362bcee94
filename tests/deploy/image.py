"""The Dockerfile carried out without a Docker engine: its stages parsed with the official
parser (the ``dockerfile`` package wraps BuildKit's), the build context cut by ``.dockerignore``
as Docker's own Python SDK cuts it, each COPY copying what it names from that context into a
folder standing for the stage's file system, and each RUN line done the way this machine can
(pip from the package registries; the CPU torch wheel from disk for the PyTorch index).

Container paths map into that folder (``/data`` -> ``<root>/data``). A RUN line this module
does not know fails the test: teach it the line rather than let the image drift from the test.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import dockerfile
from docker.utils.build import exclude_paths

from tests.deploy.envs import REPO, TORCH, build_wheel, make_venv, run


@dataclass
class Stage:
    name: str
    base: str
    commands: list = field(default_factory=list)

    def all(self, cmd: str) -> list:
        return [c for c in self.commands if c.cmd == cmd]

    def last(self, cmd: str):
        found = self.all(cmd)
        return found[-1] if found else None

    def env(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for c in self.all("ENV"):
            out.update(zip(c.value[::2], c.value[1::2]))
        return out


def stages(path: Path = REPO / "Dockerfile") -> list[Stage]:
    out: list[Stage] = []
    for command in dockerfile.parse_file(str(path)):
        if command.cmd == "FROM":
            words = command.value
            name = words[2] if len(words) == 3 and words[1].upper() == "AS" else str(len(out))
            out.append(Stage(name=name, base=words[0]))
        else:
            out[-1].commands.append(command)
    return out


def ignore_patterns(root: Path = REPO) -> list[str]:
    """``.dockerignore`` read as the Docker SDK reads it (blank lines and comments dropped)."""
    path = root / ".dockerignore"
    lines = path.read_text().splitlines() if path.is_file() else []
    return [line.strip() for line in lines if line.strip() and not line.strip().startswith("#")]


def context_files(root: Path = REPO) -> set[str]:
    """The files of the build context: the working tree less what ``.dockerignore`` excludes."""
    return {p for p in exclude_paths(str(root), ignore_patterns(root)) if (root / p).is_file()}


class Image:
    """The image's file system as a folder: ``path("/data")`` is where ``/data`` lives."""

    def __init__(self, root: Path):
        self.root = root

    def path(self, container_path: str) -> Path:
        assert container_path.startswith("/"), container_path
        return self.root / container_path.lstrip("/")


def copy_into(image: Image, workdir: str, command, context: Path, files: set[str]) -> list[str]:
    """One COPY: every source (a file or a folder of the context) to its destination, relative
    to ``workdir``; returns the context files it took."""
    *sources, dest = command.value
    assert not command.flags, f"{command.original}: flags are not handled here"
    target = dest if dest.startswith("/") else f"{workdir.rstrip('/')}/{dest}"
    taken = []
    for source in sources:
        source = source.rstrip("/")
        if source in files:
            names = {source: Path(source).name if dest.endswith("/") else ""}
        else:
            names = {f: f[len(source) + 1:] for f in files if f.startswith(source + "/")}
        assert names, f"{command.original}: {source} is not in the build context"
        for name, rel in names.items():
            out = image.path(target) / rel if rel else image.path(target)
            out.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(context / name, out)
            taken.append(name)
    return taken


@dataclass
class Built:
    """What building the image gave: the runtime stage's venv and what the image says."""

    image: Image
    bin: Path
    wheel: Path
    user: str
    env: dict[str, str]
    workdir: str
    cmd: list[str]
    healthcheck: list[str]
    volumes: list[str]
    copied: list[str]


def build(root: Path, context: Path = REPO) -> Built:
    """Carry out the Dockerfile in ``root``: the build stage into ``root/build``, the runtime
    stage into ``root/runtime`` with a fresh venv standing for its Python."""
    files = context_files(context)
    build_stage, runtime = stages()
    assert build_stage.name == "build" and runtime.base == build_stage.base
    built = Image(root / "build")
    workdir, copied = "/", []
    for command in build_stage.commands:
        if command.cmd == "WORKDIR":
            workdir = command.value[0]
        elif command.cmd == "COPY":
            copied += copy_into(built, workdir, command, context, files)
        elif command.cmd == "RUN":
            line = command.value[0]
            wheel_dir = re.fullmatch(r"pip wheel --no-deps --wheel-dir (/\S+) \.", line)
            assert wheel_dir, f"the build stage's RUN {line!r} is not known to tests/deploy"
            wheel = build_wheel(built.path(workdir), built.path(wheel_dir[1]))
        else:
            assert command.cmd in ("ENV",), command.original

    image = Image(root / "runtime")
    venv = make_venv(image.path("/usr/local"))         # the base image's Python, fresh
    pip = [venv / "python", "-m", "pip", "install", "-q"]
    user, workdir = "root", "/"
    for command in runtime.commands:
        if command.cmd == "RUN":
            line = command.value[0]
            torch = re.fullmatch(r"pip install (\S+) --index-url https://download\.pytorch\.org"
                                 r"/whl/cpu", line)
            useradd = re.fullmatch(r"useradd --create-home --uid \d+ (\w+) && mkdir -p (/\S+) && "
                                   r"chown (\w+) (/\S+)", line)
            if torch:
                # the CPU build, pinned as README and .ci/run pin it (this machine has it on disk)
                assert torch[1] == TORCH, line
                run([*pip, torch[1]])
            elif line == "pip install /wheels/*.whl":
                assert command.flags == ("--mount=type=bind,from=build,source=/wheels,"
                                         "target=/wheels",), command.original
                run([*pip, *sorted(built.path("/wheels").glob("*.whl"))])
            elif useradd:
                assert useradd[1] == useradd[3] and useradd[2] == useradd[4], line
                image.path(f"/home/{useradd[1]}").mkdir(parents=True)
                image.path(useradd[2]).mkdir(parents=True)
            else:
                raise AssertionError(f"the runtime stage's RUN {line!r} is not known to "
                                     "tests/deploy")
        elif command.cmd == "USER":
            user = command.value[0]
        elif command.cmd == "WORKDIR":
            workdir = command.value[0]
        else:
            assert command.cmd in ("ENV", "VOLUME", "EXPOSE", "HEALTHCHECK", "CMD"), \
                command.original
    health = runtime.last("HEALTHCHECK")
    assert health.value[0] == "CMD" and health.json, health.original
    return Built(image=image, bin=venv, wheel=wheel, user=user, env=runtime.env(),
                 workdir=workdir, cmd=list(runtime.last("CMD").value),
                 healthcheck=list(health.value[1:]),
                 volumes=[v for c in runtime.all("VOLUME") for v in c.value], copied=copied)


def in_image(built: Built, args: list[str], ports: dict[str, str],
             mounts: dict[str, Path] | None = None) -> list[str]:
    """A command of the image as this machine runs it: its programs from the runtime venv,
    container paths in the image's folder (or a mount's), wildcard addresses on loopback,
    ports mapped (``{"8000": "41234"}``)."""
    out = []
    for i, arg in enumerate(args):
        if i == 0 and (built.bin / arg).exists():
            arg = str(built.bin / arg)
        elif arg.startswith("/") and args[i - 1] != "-c":
            arg = str(host_path(built, arg, mounts))
        arg = arg.replace("0.0.0.0", "127.0.0.1")
        for old, new in ports.items():
            arg = re.sub(rf"(?<![\d.]){re.escape(old)}(?!\d)", new, arg)
        out.append(arg)
    return out


def host_path(built: Built, container_path: str, mounts: dict[str, Path] | None = None) -> Path:
    """Where a container path is here: under a mount that holds it, else in the image."""
    for target, source in (mounts or {}).items():
        if container_path == target or container_path.startswith(target.rstrip("/") + "/"):
            return source / container_path[len(target):].lstrip("/")
    return built.image.path(container_path)


def image_env(built: Built, extra: dict[str, str] | None = None,
              mounts: dict[str, Path] | None = None) -> dict[str, str]:
    """The image's environment with its paths mapped: the base image's PATH (the venv first),
    HOME of its user, every ENV of the runtime stage, then ``extra`` (compose's)."""
    env = {"PATH": f"{built.bin}:/usr/bin:/bin", "LANG": "C.UTF-8",
           "HOME": str(built.image.path(f"/home/{built.user}"))}
    for key, value in {**built.env, **(extra or {})}.items():
        env[key] = str(host_path(built, value, mounts)) if value.startswith("/") else value
    return env
