"""Ways to spoil a run store's file, as a failing disk or a careless hand would."""

from __future__ import annotations

import random
import sqlite3

from br2lab.runs.store import RunStore


def a_store(tmp_path, runs: int = 3) -> RunStore:
    store = RunStore(tmp_path / "runs.sqlite3")
    for i in range(runs):
        store.create_run(plan={"steps": [], "i": i}, load_g=0.0, label=f"run {i + 1}")
    return store


def closed_store(tmp_path, runs: int = 40):
    a_store(tmp_path, runs).close()
    return tmp_path / "runs.sqlite3"


def damage_page(path, page: int, seed: int = 7) -> None:
    """Random bytes over one whole page of the file (4 KiB pages)."""
    data = random.Random(seed).randbytes(4096)
    with open(path, "r+b") as f:
        f.seek((page - 1) * 4096)
        f.write(data)


def root_page(path, table: str) -> int:
    db = sqlite3.connect(path)
    try:
        return db.execute("SELECT rootpage FROM sqlite_master WHERE name=?", (table,)).fetchone()[0]
    finally:
        db.close()


def zeroed_header(path):
    with open(path, "r+b") as f:
        f.write(bytes(100))


def truncated(path):
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 3)


def random_damage(path):
    damage_page(path, root_page(path, "runs"))


def too_new(path):
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 99")
    db.close()


def a_directory(path):
    path.unlink()
    path.mkdir()


def damaged_setpoints(path):
    """Damage where opening reads nothing (the setpoints table): only a check of the whole
    file finds it before a run writes there."""
    damage_page(path, root_page(path, "setpoints"))
