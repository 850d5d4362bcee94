"""The layout is the architecture: each room of ``br2lab`` imports only the rooms its package
docstring allows (every import counted, deferred ones inside functions too). The two paths
and the loop between them are in ``docs/architecture.md``."""

from __future__ import annotations

import ast
from pathlib import Path

import br2lab

PACKAGE = Path(br2lab.__file__).parent

ALLOWED = {
    "physics": {"units", "resources", ""},
    "control": {"physics", "units", "resources"},
    "learning": {"control", "physics", "units", "resources", "cliargs", ""},
    "rig": {"physics", "units", "resources", "cliargs"},
    "runs": {"control", "physics", "units", "cliargs", ""},
    "service": {"control", "physics", "rig", "runs", "units", "resources", "cliargs", ""},
    "client": {"runs"},
    "units": set(),
    "resources": set(),
    "paper": set(),
    "errors": set(),
    "tomlfile": {"resources"},
    "cliargs": {"physics"},
}
"""Room -> the rooms it may import ("" is ``br2lab`` itself, for its version: the CLI, /health,
exports and model files carry it). ``cli`` (the
dispatcher) may import every room; ``learning`` is offline: no online room imports it."""


def _room(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return parts[0] if len(parts) > 1 else parts[0]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    found = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module == "br2lab":
            names = [f"br2lab.{a.name}" if _is_room(a.name) else "br2lab" for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        for name in names:
            if name == "br2lab":
                found.add("")
            elif name.startswith("br2lab."):
                found.add(name.split(".")[1])
    return found


def _is_room(name: str) -> bool:
    return (PACKAGE / name).is_dir() or (PACKAGE / f"{name}.py").is_file()


SHARED = {"units", "paper", "errors", "tomlfile"}
"""Constants, the paper's numbers, the field error and the TOML reader: any room may use
them."""


def test_every_room_imports_only_what_its_docstring_allows():
    offences = []
    for path in sorted(PACKAGE.rglob("*.py")):
        room = _room(path)
        if room in ("cli", "__init__"):
            continue
        for target in _imports(path) - ALLOWED[room] - SHARED - {room}:
            offences.append(f"{path.relative_to(PACKAGE)} imports br2lab.{target or ''}")
    assert offences == []


def test_every_room_says_what_it_holds_and_may_import():
    for room in ("physics", "learning", "control", "rig", "runs", "service"):
        doc = ast.get_docstring(ast.parse((PACKAGE / room / "__init__.py").read_text()))
        assert doc and "May import" in doc, room


SIBLING = "sha" + "red"     # the workplace's folder beside the repository (spelt so that
NEIGHBOUR_PATHS = (f"../{SIBLING}",) + tuple(f"{SIBLING}/{sub}" for sub in  # this file names
                                             ("reference", "paper", "MODEL"))  # it nowhere)


def test_nothing_in_the_repository_points_outside_it():
    """A fresh clone is the whole project: no file names a folder beside the repository."""
    import subprocess

    root = PACKAGE.parent
    files = subprocess.run(["git", "ls-files"], cwd=root, capture_output=True, text=True,
                           check=True).stdout.split()
    outside = []
    for name in files:
        path = root / name
        if path.suffix in {".png", ".pt", ".sqlite3", ".npz", ".lvbitx"} or not path.is_file():
            continue
        text = path.read_text(errors="ignore")
        for needle in NEIGHBOUR_PATHS:
            if needle in text:
                outside.append(f"{name}: {needle}")
    assert not outside, outside
