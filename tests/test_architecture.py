"""The layout is the architecture: each room of ``br2lab`` imports only the rooms its package
docstring allows (every import counted, deferred ones inside functions too). The two paths
and the loop between them are in ``docs/architecture.md``."""

from __future__ import annotations

import ast
import io
import re
import tokenize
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


# -- no channel names in core code (issue 20) -------------------------------------------------

REPO = PACKAGE.parent
CORE = (("br2lab", "*.py"), ("hardware/br2bridge", "*.py"), ("web", "*.js"))
"""Core code: every module of br2lab and of the bridge, and the web UI's scripts. An arm's
channels are the arm file's (``arms/``); its model files, rig files, policies, tests and docs
may name them, core code reads them from the arm."""

SHIPPED_ARMS = ("br2", "br2-two-segment")
LEGACY_NAMES = {"ACTUATORS", "MAX_KPA", "BEND_MAX_KPA", "ROT_MAX_KPA"}
"""``br2lab.units``' BR² channels and limits by another name: using them is naming them."""

NOT_YET_CHANNEL_FREE: set[str] = set()
"""Core files that still name the BR²'s channels: none since issue 20's layers (every core file
reads its channels from the arm). Kept for a file on its way out; a listed file that names none
fails too."""

_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _channel_words() -> set[str]:
    from br2lab.physics.arm import load_arm

    names = {c for arm in SHIPPED_ARMS for c in load_arm(arm).channel_names}
    return names | {f"{c}_kpa" for c in names} | LEGACY_NAMES


def _python_hits(path: Path, words: set[str]) -> list[tuple[int, str]]:
    """NAME tokens that are a channel word, and string literals (docstrings left out) that
    are one or hold ``<channel>_kpa``: prose may say "bend", code may not key on it."""
    tokens = [t for t in tokenize.generate_tokens(io.StringIO(path.read_text()).readline)
              if t.type not in (tokenize.NL, tokenize.COMMENT)]
    hits = []
    for i, tok in enumerate(tokens):
        if tok.type == tokenize.NAME and tok.string in words:
            hits.append((tok.start[0], tok.string))
        elif tok.type == tokenize.STRING or tok.type == getattr(tokenize, "FSTRING_MIDDLE", -1):
            before = tokens[i - 1].type if i else tokenize.NEWLINE
            after = tokens[i + 1].type if i + 1 < len(tokens) else tokenize.ENDMARKER
            if tok.type == tokenize.STRING and before in (
                    tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.ENCODING) \
                    and after in (tokenize.NEWLINE, tokenize.ENDMARKER):
                continue                                   # a docstring
            try:
                body = ast.literal_eval(tok.string)
            except (SyntaxError, ValueError):      # an f-string's parts
                body = None
            hits += [(tok.start[0], w) for w in _IDENTIFIER.findall(tok.string)
                     if w in words and (w == body or w.endswith("_kpa") or w in LEGACY_NAMES)]
    return hits


def _js_hits(path: Path, words: set[str]) -> list[tuple[int, str]]:
    """Identifiers of the script with its comments stripped (strings included: a JS key is a
    string)."""
    code = re.sub(r"/\*.*?\*/", lambda m: "\n" * m.group().count("\n"), path.read_text(),
                  flags=re.S)
    hits = []
    for number, line in enumerate(code.splitlines(), 1):
        line = re.sub(r"(^|[^:\"'\\])//.*", r"\1", line)
        hits += [(number, w) for w in _IDENTIFIER.findall(line) if w in words]
    return hits


def _core_files():
    for folder, pattern in CORE:
        yield from sorted((REPO / folder).rglob(pattern))


def test_no_channel_name_in_core_code():
    words = _channel_words()
    named, clean = [], []
    for path in _core_files():
        rel = path.relative_to(REPO).as_posix()
        hits = (_js_hits if path.suffix == ".js" else _python_hits)(path, words)
        if hits and rel not in NOT_YET_CHANNEL_FREE:
            named += [f"{rel}:{line}: {word}" for line, word in hits]
        if not hits and rel in NOT_YET_CHANNEL_FREE:
            clean.append(rel)
    assert not named, ("core code names a channel; read it from the arm (GET /arm, "
                       "Arm.channel_names):\n" + "\n".join(named))
    assert not clean, f"remove from NOT_YET_CHANNEL_FREE (they name no channel now): {clean}"


def test_the_channel_scan_finds_what_it_must_and_skips_prose(tmp_path):
    words = _channel_words()
    sample = tmp_path / "x.py"
    sample.write_text('"""The bend FREE (bend_kpa in a docstring)."""\n'
                      'def f(kpa):\n    """bend_kpa"""\n    # bend_kpa\n'
                      '    say = "the arm cannot bend"\n'
                      '    return kpa["bend"], rot1_kpa, f"{x}_kpa", "prox_rot2_kpa"\n')
    assert sorted(w for _, w in _python_hits(sample, words)) == \
        ["bend", "prox_rot2_kpa", "rot1_kpa"]
    script = tmp_path / "x.js"
    script.write_text("// bend\n/* rot1\n*/ const a = s.dist_bend; // rot2\n"
                      "const u = 'http://x/rot1';\n")
    assert [w for _, w in _js_hits(script, words)] == ["dist_bend", "rot1"]
