"""br2lab as a newcomer installs it: built into wheels, installed into fresh virtual environments
outside the checkout, started as the commands a user (or the image, or docker compose) types.

The installs are slow (their tests are marked so): one installation of br2lab with its
dependencies takes minutes, so each is made once a session and shared (``installed``,
``image``). pip reaches only the package registries, as on any lab computer; torch==2.13.0 is
the CPU build from this machine's disk.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.deploy.envs import (
    REPO,
    Installed,
    Process,
    build_wheel,
    copy_files,
    source_files,
)


@pytest.fixture(scope="session")
def image(tmp_path_factory):
    """The Dockerfile carried out once a session (``tests/deploy/image.py``)."""
    from tests.deploy.image import build

    return build(tmp_path_factory.mktemp("image"))


@pytest.fixture(scope="session")
def installed(image) -> Installed:
    """br2lab as the image installs it, one install a session (minutes of pip): the wheel that
    ``pip wheel --no-deps`` makes of the checkout's sources, installed with ``pip install
    torch==2.13.0`` and then the wheel into a fresh venv outside the checkout. (test_wheel.py
    checks that the checkout's own wheel is this one, file for file.)"""
    return Installed(wheel=image.wheel, bin=image.bin, root=image.image.root)


@pytest.fixture(scope="session")
def bridge_wheel(tmp_path_factory) -> Path:
    """The bridge's own wheel, ``pip wheel --no-deps`` of a copy of ``hardware/``."""
    root = tmp_path_factory.mktemp("bridge-wheel")
    names = [n.removeprefix("hardware/") for n in source_files() if n.startswith("hardware/")]
    copy_files(names, REPO / "hardware", root / "source")
    return build_wheel(root / "source", root / "dist")


@pytest.fixture
def processes():
    """Start ``Process``es; every one is stopped at the end of the test, whatever happened."""
    started: list[Process] = []

    def start(*args, **kwargs) -> Process:
        started.append(Process(*args, **kwargs))
        return started[-1]
    yield start
    for proc in reversed(started):
        proc.stop()
