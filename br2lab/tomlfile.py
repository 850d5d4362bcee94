"""Reading a TOML file a person wrote (a rig file, a sweep file): one way, with its limits.

Why here and not in each reader: ``Path.read_text`` then ``tomllib.loads`` read a FIFO or
``/dev/zero`` until memory ran out, read a file of any size before a word of it was checked, and
let 1 000 nested arrays (2 KB) out as a ``RecursionError`` traceback. ``load_toml`` reads with
``br2lab.resources.read_regular_file`` (no blocking open, regular files only, at most one byte
past the cap, the one way br2lab reads a file a person may have put anywhere) and turns every
problem into a ``TomlFileError`` whose message starts with the path; each reader wraps it in its
own error (``RigFileError``, ``SweepError``). Any room may use it.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any

from br2lab.resources import FileRefused, read_regular_file


class TomlFileError(ValueError):
    """A file that is not readable TOML within the cap; the message starts with its path."""


def load_toml(path: str | os.PathLike, max_bytes: int) -> dict[str, Any]:
    """The decoded table of the TOML file at ``path``, refused past ``max_bytes``."""
    path = Path(path)
    try:                                  # the operator named it: a link is followed
        data, _ = read_regular_file(path, limit=max_bytes, follow_symlinks=True)
    except FileNotFoundError:
        raise TomlFileError(f"{path}: no such file") from None
    except FileRefused as exc:
        raise TomlFileError(f"{path}: {exc}") from None
    except OSError as exc:
        raise TomlFileError(f"{path}: not readable ({exc.strerror})") from None
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise TomlFileError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise TomlFileError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise TomlFileError(f"{path}: nested too deeply to read") from None
