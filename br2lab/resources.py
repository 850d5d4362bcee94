"""The folders that ship with br2lab: policies, model files, rig files and the web UI; and how a
file is read from a folder anyone may drop files into (``read_regular_file``).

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

import errno
import os
import stat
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


# -- reading files from folders anyone may drop files into ----------------------------------------

class FileRefused(OSError):
    """A file br2lab will not read: not a regular file, a symbolic link where none is taken, or
    larger than its cap. The message says which, without the file's path (callers put it
    first: ``f"{path}: {exc}"``)."""


def read_regular_file(path: str | os.PathLike, *, limit: int,
                      follow_symlinks: bool = False) -> tuple[bytes, os.stat_result]:
    """The bytes of a regular file of at most ``limit`` bytes, and its ``fstat``.

    Folders such as the data folder's ``models/`` take whatever a user copies into them: a FIFO
    there would block a plain ``open`` for ever, a device (``/dev/zero`` behind a link) would
    read for ever, a link could point anywhere on the machine, and a junk file of gigabytes
    would be parsed in the service's interpreter. So the file is opened without following a
    link (unless ``follow_symlinks``: a path the operator named), without blocking, checked to
    be a regular file and within ``limit`` before a byte is read, and read to ``limit`` at most
    (it may grow meanwhile). ``FileRefused`` says why it was not read; other ``OSError``s
    (missing, unreadable) pass through.
    """
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    if not follow_symlinks:
        flags |= getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        if exc.errno == errno.ELOOP and not follow_symlinks:
            raise FileRefused("a symbolic link (not followed: a file here must be the file "
                              "itself)") from None
        raise
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise FileRefused(f"not a regular file (a {_kind(info.st_mode)})")
        if info.st_size > limit:
            raise FileRefused(f"larger than {limit} bytes, the most such a file may be (it "
                              f"holds {info.st_size})")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise FileRefused(f"larger than {limit} bytes, the most such a file may be (it "
                              "grew while it was read)")
        return b"".join(chunks), info
    finally:
        os.close(fd)


def file_key(info: os.stat_result) -> tuple[int, int, int, int]:
    """What says a file is still the one read before: device, inode, size, modification time."""
    return (info.st_dev, info.st_ino, info.st_size, info.st_mtime_ns)


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "directory"), (stat.S_ISFIFO, "FIFO"),
                       (stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device"),
                       (stat.S_ISSOCK, "socket"), (stat.S_ISLNK, "symbolic link")):
        if test(mode):
            return name
    return "special file"
