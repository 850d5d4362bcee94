"""The folders that ship with br2lab: policies, model files, rig files and the web UI.

In the repository they are top-level folders (``policies/``, ``models/``, ``rigs/``, ``web/``);
pyproject.toml maps each into the package (``br2lab.policies`` = ``policies/``, ...), so a
wheel, ``pipx install``, the Docker image and an editable checkout all find them the same way,
as package data through ``importlib.resources``, whatever the working folder. Each has an
environment variable or an option where a lab needs another place (``BR2LAB_POLICY_DIR``,
``BR2LAB_MODEL_DIR``, ``--rig FILE``).

A new shipped folder is one line in pyproject.toml's ``[tool.setuptools.package-dir]`` and one
name in ``SHIPPED``, plus an ``__init__.py`` in the folder: setuptools' editable installs import
a mapped folder only when it is a regular package (pypa/setuptools#4943).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

SHIPPED = ("policies", "models", "rigs", "web", "arms")
"""The shipped folders, each the package ``br2lab.<name>``."""


def shipped(name: str) -> Path:
    """The shipped folder ``name`` (one of ``SHIPPED``) on disk."""
    if name not in SHIPPED:
        raise ValueError(f"{name!r} is not a shipped folder (shipped: {', '.join(SHIPPED)})")
    folder = files(f"br2lab.{name}")
    if not isinstance(folder, Path):    # a zipped install: the service needs real files
        raise RuntimeError(f"br2lab.{name} is not a folder on disk: install br2lab unzipped")
    return folder


POLICIES_DIR = shipped("policies")
MODELS_DIR = shipped("models")
RIGS_DIR = shipped("rigs")
WEB_DIR = shipped("web")
ARMS_DIR = shipped("arms")
