"""The run store: every run, its plan, each applied setpoint, each digitizer sample, each event.

SQLite in WAL mode, one file in the data folder (``$BR2LAB_DATA_DIR`` or ``~/.local/share/br2lab``),
nothing to set up. Every write is its own committed transaction, made as it happens, so a crash of
the service loses nothing that was acknowledged: a setpoint is stored before the executor reports it
applied, a typed-in sample before the HTTP reply. ``synchronous=FULL`` also survives an
operating-system crash or a power cut, at the price of one fsync per write.

On open, an older store is upgraded in place (``PRAGMA user_version`` and ``MIGRATIONS``; every
run is kept), and runs that were live (``running``, ``paused``, ``aborting``) or not yet started
(``pending``) when the previous process died are marked ``interrupted``: a run never resumes by
itself after a restart. So one process at a time may own a data folder: ``hold_data_folder``
takes an exclusive lock (``flock`` on ``lock`` in the folder, released by the kernel when the
process dies) before the store is opened; a second process gets ``DataFolderBusy`` and touches
nothing. A store opened ``read_only`` (a command beside a running service) takes no lock and
writes nothing.

Events carry one global, increasing id: the Server-Sent-Events stream uses it as its event id, so
a client that reconnects with ``Last-Event-ID`` resumes exactly where it stopped.

Faults of the store itself are named, never a traceback or a 500:

* At open, a file that is not a run store, is damaged (``PRAGMA quick_check``) or was written by
  a newer release is refused (``StoreDamaged``, ``StoreVersionError``; ``br2lab serve`` exits 2).
  Damage a read finds later marks the store damaged: every write is refused from then on.
* A write that fails (a full disk, an I/O error, a file-size limit) raises ``StoreWriteError``
  and stores nothing of it, and ``write_error`` says why until a write succeeds again. The
  first such failure makes room: the data folder's reserve (``RESERVE_FILE``, a megabyte kept
  for this) is deleted and the WAL checkpointed and truncated. The writes that must not be
  lost, a run's outcome and the rig-wide events (an e-stop, a clear), are then kept in memory
  when even that fails (``kept``): reads show the outcomes as if stored, and they are written,
  in order, before anything else once the store writes again (``recover``).
* A row whose JSON cannot be read is listed with ``damaged`` naming the column; reading that
  run whole (its report, its export) is ``StoreDamaged``.
"""

from __future__ import annotations

import csv
import errno
import fcntl
import io
import json
import logging
import os
import sqlite3
import threading
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from br2lab.physics.arm import ALIAS_SUFFIX, LEGACY_ARM, load_arm, pressure_aliases

log = logging.getLogger("br2lab.runs.store")

LIVE_STATES = ("running", "paused", "suspended", "aborting")
"""Run states that hold the rig."""

END_STATES = ("done", "aborted", "estopped", "failed", "interrupted")
"""Terminal run states, each its own outcome with its reason: done (every step applied),
aborted (by the operator), estopped (an e-stop ended it), failed (a fault: a lost bridge, a
refused setpoint, a digitizer in its own frame, ...), interrupted (the service died while the
run was live)."""

RUN_STATES = ("pending",) + LIVE_STATES + END_STATES

SCHEMA_VERSION = 5
"""``PRAGMA user_version`` of a store this release writes. 0 is the first release's store (no
version yet); ``MIGRATIONS[v]`` takes a store from version v to v + 1."""

QUEUE_SCHEMA = """
CREATE TABLE queue (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    position    REAL NOT NULL,            -- the order of the pending items
    kind        TEXT NOT NULL,            -- run | calibration | load_estimate | prompt
    request     TEXT NOT NULL,            -- the item's request body as JSON ({text} for a prompt)
    label       TEXT NOT NULL DEFAULT '',
    meta        TEXT NOT NULL DEFAULT '{}', -- the lab's own key/values
    state       TEXT NOT NULL,            -- pending | running | waiting | done | failed
    run_id      INTEGER REFERENCES runs(id),
    reason      TEXT NOT NULL DEFAULT '',
    created_at  REAL NOT NULL,
    started_at  REAL,
    ended_at    REAL
);
"""
"""The session queue (``br2lab.service.queue``): its items, pending and ended, kept over
restarts."""

SCHEMA = """
CREATE TABLE runs (
    id          INTEGER PRIMARY KEY,
    label       TEXT NOT NULL DEFAULT '',
    state       TEXT NOT NULL,
    reason      TEXT NOT NULL DEFAULT '',
    load_g      REAL NOT NULL,
    policy      TEXT NOT NULL DEFAULT '',
    method      TEXT NOT NULL DEFAULT '',
    settle_s    REAL NOT NULL DEFAULT 0,
    plan        TEXT NOT NULL,            -- the PressurePlan as JSON
    meta        TEXT NOT NULL DEFAULT '{}', -- rig identity, calibration id, model and policy hashes
    created_at  REAL NOT NULL,            -- wall clock, seconds since the epoch
    started_at  REAL,
    ended_at    REAL,
    kind        TEXT NOT NULL DEFAULT 'open_loop', -- the controller that ran it
    controller  TEXT NOT NULL DEFAULT '{}'         -- its settings as JSON
);
CREATE TABLE setpoints (
    id          INTEGER PRIMARY KEY,
    run_id      INTEGER NOT NULL REFERENCES runs(id),
    step        INTEGER NOT NULL,         -- the run's own count of setpoints sent, from 0
    waypoint    INTEGER NOT NULL,
    applied     TEXT NOT NULL DEFAULT '{}', -- what the regulator driver reported applied
    t_mono      REAL NOT NULL,
    t_wall      REAL NOT NULL,
    kind        TEXT NOT NULL DEFAULT 'move', -- move | vent | hold | correction | ...
    plan_step   INTEGER,                  -- the plan's step it carries out; NULL for others
    pressures_kpa TEXT NOT NULL DEFAULT '{}' -- {channel: kPa} sent, every channel of the arm
);
CREATE TABLE samples (
    id          INTEGER PRIMARY KEY,
    run_id      INTEGER NOT NULL REFERENCES runs(id),
    step        INTEGER NOT NULL,
    waypoint    INTEGER NOT NULL,
    x_m         REAL NOT NULL,            -- the tip: the mean of the raw samples
    y_m         REAL NOT NULL,
    z_m         REAL NOT NULL,
    source      TEXT NOT NULL,            -- sim | microscribe | manual
    n_averaged  INTEGER NOT NULL DEFAULT 1,
    t_mono      REAL NOT NULL,
    t_wall      REAL NOT NULL,
    raw         TEXT NOT NULL DEFAULT '[]', -- every sample averaged, [[x, y, z], ...] in metres
    applied_kpa TEXT NOT NULL DEFAULT '{}', -- what the DAC commanded when the tip was taken
    measured_kpa TEXT NOT NULL DEFAULT '{}' -- what the regulators reported reaching (if they do)
);
CREATE TABLE events (
    id          INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id      INTEGER,                  -- NULL for rig-wide events (e-stop, clear)
    kind        TEXT NOT NULL,            -- state | setpoint | sample | fault | info
    data        TEXT NOT NULL,
    t_wall      REAL NOT NULL
);
CREATE INDEX setpoints_run ON setpoints(run_id, step);
CREATE INDEX samples_run ON samples(run_id, step);
CREATE INDEX events_run ON events(run_id, id);
""" + QUEUE_SCHEMA
"""The schema of a new store (version ``SCHEMA_VERSION``)."""


def _pressures_by_channel(db: sqlite3.Connection) -> None:
    """v3 -> v4: the BR²'s three pressure columns of every setpoint become one JSON object
    ``pressures_kpa`` {channel: kPa}, each value exactly the stored REAL (Python's float repr
    round-trips); then the columns go. Every store before v4 is the BR²'s (the only arm then)."""
    channels = load_arm(LEGACY_ARM).channel_names
    columns = [f"{c}_kpa" for c in channels]
    db.execute("ALTER TABLE setpoints ADD COLUMN pressures_kpa TEXT NOT NULL DEFAULT '{}'")
    rows = db.execute(f"SELECT id, {', '.join(columns)} FROM setpoints").fetchall()
    db.executemany("UPDATE setpoints SET pressures_kpa=? WHERE id=?",
                   [(json.dumps(dict(zip(channels, tuple(row)[1:]))), row[0]) for row in rows])
    for column in columns:
        db.execute(f"ALTER TABLE setpoints DROP COLUMN {column}")


MIGRATIONS = {
    0: """
ALTER TABLE runs ADD COLUMN kind TEXT NOT NULL DEFAULT 'open_loop';
ALTER TABLE runs ADD COLUMN controller TEXT NOT NULL DEFAULT '{}';
ALTER TABLE setpoints ADD COLUMN kind TEXT NOT NULL DEFAULT 'move';
ALTER TABLE setpoints ADD COLUMN plan_step INTEGER;
UPDATE setpoints SET plan_step = step;
UPDATE setpoints SET kind = COALESCE((SELECT json_extract(r.plan, '$.steps[' || setpoints.step
    || '].kind') FROM runs r WHERE r.id = setpoints.run_id), 'move');
ALTER TABLE samples ADD COLUMN raw TEXT NOT NULL DEFAULT '[]';
ALTER TABLE samples ADD COLUMN applied_kpa TEXT NOT NULL DEFAULT '{}';
ALTER TABLE samples ADD COLUMN measured_kpa TEXT NOT NULL DEFAULT '{}';
""",
    1: "",
    2: """
UPDATE runs SET state = 'aborted' WHERE state = 'failed' AND reason LIKE 'aborted:%';
UPDATE runs SET state = 'estopped' WHERE state = 'failed' AND reason LIKE 'e-stop:%';
""",
    3: _pressures_by_channel,
    4: QUEUE_SCHEMA,
}
"""From the first release (0): runs know their controller, setpoints their kind and plan step
(an open-loop run of that release applied its plan's steps in order, so plan_step = step),
samples their raw readings and the pressures reached. Version 1 was never released. From 2:
aborts and e-stops, stored as failed runs with their reason, get outcomes of their own. From
3: a setpoint's pressures by channel name (``_pressures_by_channel``: a step in Python, since
SQLite's JSON functions print a REAL to 15 digits). From 4: the session queue's items."""



class StoreFault(RuntimeError):
    """The run store cannot be used as asked (the service answers 503 with the message)."""


class StoreVersionError(StoreFault):
    """The store was written by a newer br2lab: opening it could lose what that release keeps."""


class StoreDamaged(StoreFault):
    """The store's file is not a run store, or is damaged; or one run's row cannot be read."""


class StoreWriteError(StoreFault):
    """A write failed (a full disk, an I/O error): nothing of it was stored."""


RESERVE_FILE = "store-reserve"
RESERVE_BYTES = 1 << 20
"""Room kept beside the store, given up when its disk fills so that the writes that must not be
lost (a run's outcome, an e-stop, a clear) still go in; made again once the store writes."""

_DAMAGE = ("SQLITE_CORRUPT", "SQLITE_NOTADB")
_NO_WRITE = ("SQLITE_FULL", "SQLITE_IOERR", "SQLITE_READONLY", "SQLITE_CANTOPEN")


TOKEN_FILE = "token"
"""The service's token in the data folder (mode 0600), beside the run store."""


def default_data_dir() -> Path:
    """``$BR2LAB_DATA_DIR``, else ``~/.local/share/br2lab`` (read when called, never at import)."""
    env = os.environ.get("BR2LAB_DATA_DIR")
    return Path(env) if env else Path.home() / ".local" / "share" / "br2lab"


class RunNotFound(KeyError):
    """No run with that id."""


class QueueItemNotFound(KeyError):
    """No queue item with that id."""


QUEUE_STATES = ("pending", "running", "waiting", "done", "failed")
"""A queue item: pending (not started), running (its run is live), waiting (a prompt for the
operator), and its ends: done, failed (its run did not end done, or it could not start)."""
QUEUE_END_STATES = ("done", "failed")


class DataFolderBusy(RuntimeError):
    """Another process owns the data folder (its lock is held)."""


LOCK_FILE = "lock"
_held: dict[Path, list] = {}        # folder -> [open lock file, holders in this process]
_held_guard = threading.Lock()


def hold_data_folder(folder: str | Path) -> Path:
    """Take the data folder's exclusive lock for this process (re-entrant within it); raise
    ``DataFolderBusy`` naming the holder's pid when another process has it. Creates the folder
    and its lock file only when they are missing, and writes nothing else before it holds the
    lock. Returns the folder; ``release_data_folder`` undoes one hold."""
    folder = Path(folder).resolve()
    with _held_guard:
        if folder in _held:
            _held[folder][1] += 1
            return folder
        folder.mkdir(parents=True, exist_ok=True)
        f = open(folder / LOCK_FILE, "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "?"
            f.close()
            raise DataFolderBusy(f"the data folder {folder} is in use by another br2lab "
                                 f"service (pid {holder}); stop it, or give this one "
                                 "another --data-dir") from None
        try:                   # the pid is for the message above; a full disk keeps none
            os.ftruncate(f.fileno(), 0)
            os.write(f.fileno(), f"{os.getpid()}\n".encode())
        except OSError as exc:
            log.warning("the data folder's lock holds no pid: %s", exc)
        _held[folder] = [f, 1]
        return folder


def release_data_folder(folder: str | Path) -> None:
    folder = Path(folder).resolve()
    with _held_guard:
        entry = _held.get(folder)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] == 0:
            del _held[folder]
            entry[0].close()                # closing the file releases the flock


@dataclass(frozen=True)
class Event:
    id: int
    run_id: int | None
    kind: str
    data: dict[str, Any]
    t_wall: float


class RunStore:
    """Thread-safe access to the SQLite run store (one connection behind a lock)."""

    def __init__(self, path: str | Path | None = None, *, synchronous: str = "FULL",
                 read_only: bool = False):
        """Open (creating, upgrading, marking interrupted runs) the store at ``path``; with
        ``read_only`` open it only to read, as a command may beside a running service: nothing
        is written, and a store of another schema version is refused."""
        self.path = Path(path) if path is not None else default_data_dir() / "runs.sqlite3"
        self._folder = None
        self._lock = threading.RLock()
        self.write_error: str | None = None
        """Why the last write failed; None once a write succeeds."""
        self.damage: str | None = None
        """The damage a read found after the store was opened: no write is made from then on."""
        self._kept: list[tuple] = []
        """Writes that must not be lost, waiting for the store to write again, in order."""
        self.no_room: str | None = None
        """Why there is no reserve (no room for it): no run starts until there is."""
        if read_only:
            if not self.path.is_file():
                raise RunNotFound(f"no run store at {self.path}")
            self._db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True,
                                       check_same_thread=False, isolation_level=None)
            self._db.row_factory = sqlite3.Row
            version = self._db.execute("PRAGMA user_version").fetchone()[0]
            if version != SCHEMA_VERSION:
                self._db.close()
                raise StoreVersionError(
                    f"{self.path} has schema version {version}, this br2lab reads "
                    f"{SCHEMA_VERSION}: let the service (br2lab serve) open it once to upgrade")
            self.upgraded_from, self.interrupted_on_open = None, []
            return
        self._folder = hold_data_folder(self.path.parent)   # before anything is read or marked
        try:
            try:
                self._open(synchronous)
            except StoreWriteError:               # a full disk: the reserve makes room once
                if not self._give_up_reserve():
                    raise
                self._db.close()
                self._open(synchronous)
        except BaseException:
            self.close()
            raise
        self.no_room = self._ensure_reserve()

    def _open(self, synchronous: str) -> None:
        if self.path.exists() and not self.path.is_file():
            raise StoreDamaged(f"the run store {self.path} is not a file: move it away (a new "
                               "store is made in its place) or give another --data-dir")
        try:
            self._db = sqlite3.connect(self.path, check_same_thread=False,
                                       isolation_level=None)
            self._db.row_factory = sqlite3.Row
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(f"PRAGMA synchronous={synchronous}")
            self._db.execute("PRAGMA foreign_keys=ON")
            problems = [row[0] for row in self._db.execute("PRAGMA quick_check(5)")]
            if problems != ["ok"]:
                raise StoreDamaged(self._unreadable("; ".join(problems)))
            self.upgraded_from = self._upgrade()
        except sqlite3.DatabaseError as exc:
            if _code(exc).startswith(_DAMAGE):
                raise StoreDamaged(self._unreadable(exc)) from None
            if _code(exc).startswith(_NO_WRITE):
                raise StoreWriteError(f"the run store {self.path} cannot be opened to write "
                                      f"({exc}): free space in its disk") from None
            raise
        self.interrupted_on_open = self._mark_interrupted()
        self._end_open_queue_items()

    def _unreadable(self, why) -> str:
        return (f"the run store {self.path} is damaged ({why}): restore it from a backup, or "
                "move it away to start a new one")

    def close(self) -> None:
        with self._lock:
            if self._kept and self.damage is None:
                try:                          # a last chance for what is kept
                    self._write_kept()
                except StoreFault as exc:
                    log.error("run store closed with %d write(s) not stored: %s",
                              len(self._kept), exc)
            db = getattr(self, "_db", None)
            if db is not None:
                db.close()
        folder, self._folder = self._folder, None
        if folder is not None:
            release_data_folder(folder)

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        """One committed write; StoreWriteError (nothing stored) when it cannot be made. What
        is kept is written first, so writes reach the file in the order they were made."""
        with self._lock:
            if self.damage is not None:
                raise StoreDamaged(f"the run store is damaged ({self.damage}): nothing is "
                                   "written to it")
            if self._kept:
                self._write_kept()
            with self._committed() as db:
                yield db

    @contextmanager
    def _committed(self) -> Iterator[sqlite3.Connection]:
        try:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
                self._db.execute("COMMIT")
            except BaseException:
                if self._db.in_transaction:
                    try:
                        self._db.execute("ROLLBACK")
                    except sqlite3.Error:
                        pass                  # rolled back already (a failed COMMIT may)
                raise
        except sqlite3.DatabaseError as exc:
            raise self._failed(exc) from None
        if self.write_error is not None:
            log.warning("the run store writes again (after: %s)", self.write_error)
            self.write_error = None

    def _failed(self, exc: sqlite3.DatabaseError) -> Exception:
        """What a failed write raises; the first failure for want of room makes some."""
        code = _code(exc)
        if code.startswith(_DAMAGE):
            self.damage = f"{exc}"
            return StoreDamaged(f"the run store is damaged ({exc}): restore it from a backup")
        if not code.startswith(_NO_WRITE):
            return exc                           # a bug (SQL, a constraint): as it is
        first = self.write_error is None
        self.write_error = f"{exc} ({code})"
        if first:
            log.error("the run store could not write: %s", self.write_error)
            self._make_room()
        return StoreWriteError(f"the run store could not write: {exc}; free space in the "
                               "data folder's disk (runs are refused until it writes again)")

    def _give_up_reserve(self) -> bool:
        try:
            (self.path.parent / RESERVE_FILE).unlink()
            return True
        except OSError:
            return False

    def checkpoint(self) -> bool:
        """Move the write-ahead log into the database file and empty it, under the store's
        lock (the connection is shared with the executor's thread); whether it was emptied.
        After it, any write grows a file: what a full disk refuses."""
        with self._lock:
            try:
                busy, _, _ = self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
            except sqlite3.Error as exc:
                log.debug("WAL not truncated: %s", exc)
                return False
            return not busy

    def _make_room(self) -> None:
        self._give_up_reserve()
        self.checkpoint()

    def _ensure_reserve(self) -> str | None:
        """Make the reserve if it is missing; why not when its disk has no room for it (then
        no run may start: it would have none for its outcome). A file system that cannot
        allocate ahead goes without."""
        path = self.path.parent / RESERVE_FILE
        if path.exists():
            return None
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            return None
        except OSError as exc:
            return self._no_room(exc)
        try:
            os.posix_fallocate(fd, 0, RESERVE_BYTES)
        except OSError as exc:
            os.close(fd)
            path.unlink(missing_ok=True)
            return self._no_room(exc)
        os.close(fd)
        return None

    @staticmethod
    def _no_room(exc: OSError) -> str | None:
        if exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
            return (f"the data folder's disk has no room for the store's reserve of "
                    f"{RESERVE_BYTES >> 20} MiB ({exc.strerror})")
        log.warning("the run store goes without a reserve: %s", exc)
        return None

    def _write_kept(self) -> None:
        with self._committed() as db:
            for item in self._kept:
                if item[0] == "state":
                    _, run_id, state, reason, t = item
                    db.execute("UPDATE runs SET state=?, reason=?, ended_at=? WHERE id=?",
                               (state, reason, t, run_id))
                    self._insert_event(db, run_id, "state", {"state": state, "reason": reason,
                                                             "kept": True}, t)
                else:
                    _, run_id, kind, data, t = item
                    self._insert_event(db, run_id, kind, data | {"kept": True}, t)
        log.warning("the run store wrote %d kept write(s)", len(self._kept))
        self._kept = []

    @property
    def kept(self) -> int:
        """Writes waiting in memory for the store to write again."""
        return len(self._kept)

    def recover(self) -> None:
        """Make sure the store can take a new run, or StoreFault naming why not: damage, a
        write that fails still, no room for its reserve. Once it writes, what was kept is
        written first and a note of it stored."""
        with self._lock:
            if self.damage is not None or self.write_error is not None or self._kept:
                before = self.write_error
                with self._transaction() as db:
                    self._insert_event(db, None, "info", {"store": "writes again",
                                                          "after": before})
            self.no_room = self._ensure_reserve()
            if self.no_room is not None:
                raise StoreWriteError(f"{self.no_room}: free space (runs are refused until "
                                      "there is room for their outcome)")

    def status(self) -> dict[str, Any]:
        """For GET /health: whether the store can take a run (trying again if it could not),
        and why not."""
        try:
            self.recover()
        except StoreFault:
            pass
        except sqlite3.Error as exc:
            log.debug("store status: %s", exc)
        error = self.damage or self.write_error or self.no_room
        return {"writable": error is None, "error": error, "kept_writes": len(self._kept)}

    def _upgrade(self) -> int | None:
        """Create a new store, or migrate an older one step by step, each step in one
        transaction (a crash leaves the store at one version or the next, never between).
        Returns the version it was upgraded from (None when it was new or current)."""
        with self._lock:
            version = self._db.execute("PRAGMA user_version").fetchone()[0]
            tables = {row[0] for row in self._db.execute(
                "SELECT name FROM sqlite_master WHERE type='table'")}
            if version > SCHEMA_VERSION:
                raise StoreVersionError(
                    f"the run store {self.path} has schema version {version}, newer than this "
                    f"br2lab's {SCHEMA_VERSION}: open it with the release that wrote it")
            if "runs" not in tables:
                self._script(SCHEMA + f"PRAGMA user_version = {SCHEMA_VERSION};")
                return None
            start = version
            while version < SCHEMA_VERSION:
                self._script(MIGRATIONS[version], f"PRAGMA user_version = {version + 1};")
                version += 1
            return start if start != SCHEMA_VERSION else None

    def _script(self, *steps) -> None:
        """Run steps as one transaction (``executescript`` would commit on its own): each a
        script of statements, or a function of the connection (a migration in Python)."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            for step in steps:
                if callable(step):
                    step(self._db)
                    continue
                for statement in _statements(step):
                    self._db.execute(statement)
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def _mark_interrupted(self) -> list[int]:
        unfinished = ("pending",) + LIVE_STATES      # pending: created, never started
        with self._lock:
            ids = [row["id"] for row in self._db.execute(
                f"SELECT id FROM runs WHERE state IN ({','.join('?' * len(unfinished))})",
                unfinished)]
        for run_id in ids:
            try:                  # a full disk at start: kept, and runs refused until stored
                self.set_state(run_id, "interrupted", "the service stopped while the run was "
                                                      "live; it is not resumed")
            except StoreWriteError as exc:
                log.error("run %d not marked interrupted yet: %s", run_id, exc)
        return ids

    def _end_open_queue_items(self) -> None:
        """A queue item that was running or waiting when the service died has failed: the
        queue itself never starts again by itself after a restart."""
        with self._lock:
            ids = [row["id"] for row in self._db.execute(
                "SELECT id FROM queue WHERE state IN ('running', 'waiting')")]
        for item_id in ids:
            try:
                self.queue_set(item_id, "failed", reason="the service stopped while the item "
                                                         "was under way")
            except StoreWriteError as exc:
                log.error("queue item %d not marked failed yet: %s", item_id, exc)

    # -- writes ------------------------------------------------------------------------------

    def create_run(self, *, plan: dict, load_g: float, policy: str = "", method: str = "",
                   settle_s: float = 0.0, label: str = "", meta: dict | None = None,
                   kind: str = "open_loop", controller: dict | None = None) -> int:
        """A new run, ``pending`` until the executor starts it. ``kind`` names the controller
        that will run it and ``controller`` its settings (kept with the data)."""
        with self._transaction() as db:
            cursor = db.execute(
                "INSERT INTO runs (label, state, load_g, policy, method, settle_s, plan, meta, "
                "created_at, kind, controller) VALUES (?, 'pending', ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (label, load_g, policy, method, settle_s, json.dumps(plan),
                 json.dumps(meta or {}), time.time(), kind, json.dumps(controller or {})))
            run_id = int(cursor.lastrowid)
            self._insert_event(db, run_id, "state", {"state": "pending"})
        return run_id

    def set_state(self, run_id: int, state: str, reason: str = "") -> Event:
        """A run's new state. An outcome (``END_STATES``) that cannot be written is kept, shown
        by reads and written once the store can; StoreWriteError says so all the same."""
        if state not in RUN_STATES:
            raise ValueError(f"state must be one of {RUN_STATES}, got {state!r}")
        now = time.time()
        try:
            with self._transaction() as db:
                self._require(db, run_id)
                db.execute("UPDATE runs SET state=?, reason=? WHERE id=?",
                           (state, reason, run_id))
                if state == "running":
                    db.execute("UPDATE runs SET started_at=COALESCE(started_at, ?), "
                               "ended_at=NULL WHERE id=?", (now, run_id))   # NULL: resumed
                if state in END_STATES:
                    db.execute("UPDATE runs SET ended_at=? WHERE id=?", (now, run_id))
                data = {"state": state, **({"reason": reason} if reason else {})}
                return self._insert_event(db, run_id, "state", data)
        except StoreWriteError:
            if state in END_STATES:
                with self._lock:
                    self._kept.append(("state", run_id, state, reason, now))
            raise

    def record_setpoint(self, run_id: int, *, step: int, waypoint: int,
                        pressures_kpa: Mapping[str, float], kind: str = "move",
                        plan_step: int | None = None, t_mono: float | None = None) -> int:
        """Store a setpoint *before* it is sent, so a crash can never hide a pressure that may
        have reached the arm; ``confirm_setpoint`` adds what the bridge applied. Returns the
        row id. A row whose ``applied`` is empty was sent but never confirmed."""
        t_mono = time.monotonic() if t_mono is None else t_mono
        with self._transaction() as db:
            cursor = db.execute(
                "INSERT INTO setpoints (run_id, step, waypoint, pressures_kpa, applied, t_mono, "
                "t_wall, kind, plan_step) VALUES (?, ?, ?, ?, '{}', ?, ?, ?, ?)",
                (run_id, step, waypoint, json.dumps({c: float(v) for c, v in
                                                     pressures_kpa.items()}),
                 t_mono, time.time(), kind, plan_step))
            return int(cursor.lastrowid)

    def confirm_setpoint(self, setpoint_id: int, applied: dict) -> Event:
        """Record what the bridge applied for a stored setpoint; emits the ``setpoint`` event."""
        with self._transaction() as db:
            row = db.execute("SELECT * FROM setpoints WHERE id=?", (setpoint_id,)).fetchone()
            if row is None:
                raise KeyError(f"no setpoint with id {setpoint_id}")
            db.execute("UPDATE setpoints SET applied=? WHERE id=?",
                       (json.dumps(applied), setpoint_id))
            pressures = json.loads(row["pressures_kpa"])
            data = {"step": row["step"], "waypoint": row["waypoint"], "pressures_kpa": pressures,
                    **pressure_aliases(pressures), "kind": row["kind"],
                    "plan_step": row["plan_step"],
                    "applied": applied, "t_mono": row["t_mono"]}
            return self._insert_event(db, row["run_id"], "setpoint", data)

    def record_sample(self, run_id: int, *, step: int, waypoint: int, tip_m, source: str,
                      n_averaged: int = 1, raw=None, applied_kpa: dict | None = None,
                      measured_kpa: dict | None = None, t_mono: float | None = None) -> Event:
        """Store a tip (the mean of ``raw``, the samples averaged) with the pressures the DAC
        commanded and the regulators reported when it was taken."""
        x, y, z = (float(v) for v in tip_m)
        raw = [[float(v) for v in r] for r in (raw if raw is not None else [(x, y, z)])]
        t_mono = time.monotonic() if t_mono is None else t_mono
        now = time.time()
        data = {"step": step, "waypoint": waypoint, "tip_m": [x, y, z], "source": source,
                "n_averaged": n_averaged, "t_mono": t_mono, "applied_kpa": applied_kpa or {},
                "measured_kpa": measured_kpa or {}}
        with self._transaction() as db:
            db.execute(
                "INSERT INTO samples (run_id, step, waypoint, x_m, y_m, z_m, source, n_averaged, "
                "t_mono, t_wall, raw, applied_kpa, measured_kpa) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (run_id, step, waypoint, x, y, z, source, n_averaged, t_mono, now,
                 json.dumps(raw), json.dumps(applied_kpa or {}), json.dumps(measured_kpa or {})))
            return self._insert_event(db, run_id, "sample", data)

    def record_event(self, run_id: int | None, kind: str, data: dict, *,
                     keep: bool = False) -> Event | None:
        """Store an event; with ``keep`` (an e-stop, a clear: never lost), one that cannot be
        written now is kept and written once the store can (None is returned then)."""
        try:
            with self._transaction() as db:
                return self._insert_event(db, run_id, kind, data)
        except StoreWriteError as exc:
            if not keep:
                raise
            with self._lock:
                self._kept.append(("event", run_id, kind, data, time.time()))
            log.error("%s event kept until the store writes: %s", kind, exc)
            return None

    def record_resume(self, run_id: int, where: dict) -> Event:
        """An interrupted run resumed: ``where`` (waypoint, plan step, first new step) goes to
        its ``meta.resumed`` list, for its report, and to a ``resumed_after_restart`` event."""
        with self._transaction() as db:
            meta = json.loads(self._require(db, run_id)["meta"])
            meta["resumed"] = [*meta.get("resumed", []), where]
            db.execute("UPDATE runs SET meta=? WHERE id=?", (json.dumps(meta), run_id))
            return self._insert_event(db, run_id, "resumed_after_restart", where)

    def _insert_event(self, db, run_id, kind, data, t_wall: float | None = None) -> Event:
        now = time.time() if t_wall is None else t_wall
        cursor = db.execute("INSERT INTO events (run_id, kind, data, t_wall) VALUES (?, ?, ?, ?)",
                            (run_id, kind, json.dumps(data), now))
        return Event(int(cursor.lastrowid), run_id, kind, data, now)

    # -- the session queue -------------------------------------------------------------------

    def queue_add(self, *, kind: str, request: dict, label: str = "",
                  meta: dict | None = None) -> dict[str, Any]:
        """A pending item at the end of the queue."""
        with self._transaction() as db:
            last = db.execute("SELECT MAX(position) FROM queue").fetchone()[0]
            cursor = db.execute(
                "INSERT INTO queue (position, kind, request, label, meta, state, created_at) "
                "VALUES (?, ?, ?, ?, ?, 'pending', ?)",
                ((last or 0.0) + 1.0, kind, json.dumps(request), label, json.dumps(meta or {}),
                 time.time()))
            return self._queue_item(db, int(cursor.lastrowid))

    def queue_set(self, item_id: int, state: str, *, reason: str = "",
                  run_id: int | None = None) -> dict[str, Any]:
        """An item's new state (and the run it started); the times follow the state."""
        if state not in QUEUE_STATES:
            raise ValueError(f"state must be one of {QUEUE_STATES}, got {state!r}")
        now = time.time()
        with self._transaction() as db:
            self._queue_item(db, item_id)
            db.execute("UPDATE queue SET state=?, reason=?, run_id=COALESCE(?, run_id) "
                       "WHERE id=?", (state, reason, run_id, item_id))
            if state in ("running", "waiting"):
                db.execute("UPDATE queue SET started_at=COALESCE(started_at, ?) WHERE id=?",
                           (now, item_id))
            if state in QUEUE_END_STATES:
                db.execute("UPDATE queue SET ended_at=? WHERE id=?", (now, item_id))
            if state == "pending":
                db.execute("UPDATE queue SET started_at=NULL, ended_at=NULL WHERE id=?",
                           (item_id,))
            return self._queue_item(db, item_id)

    def queue_move(self, item_id: int, index: int) -> list[dict[str, Any]]:
        """Put a pending item at ``index`` among the pending ones (clamped); their new order."""
        with self._transaction() as db:
            item = self._queue_item(db, item_id)
            if item["state"] != "pending":
                raise ValueError(f"queue item {item_id} is {item['state']}: only a pending "
                                 "item moves")
            ids = [row[0] for row in db.execute(
                "SELECT id FROM queue WHERE state='pending' AND id<>? ORDER BY position, id",
                (item_id,))]
            ids.insert(max(0, min(index, len(ids))), item_id)
            db.executemany("UPDATE queue SET position=? WHERE id=?",
                           [(float(i + 1), n) for i, n in enumerate(ids)])
        return self.queue_items(("pending",))

    def queue_remove(self, item_id: int) -> None:
        """Take a pending item out of the queue (it was never started: nothing to keep)."""
        with self._transaction() as db:
            item = self._queue_item(db, item_id)
            if item["state"] != "pending":
                raise ValueError(f"queue item {item_id} is {item['state']}: only a pending "
                                 "item is removed (an ended one is history)")
            db.execute("DELETE FROM queue WHERE id=?", (item_id,))

    def queue_items(self, states=None, *, limit: int = 1000) -> list[dict[str, Any]]:
        """Items in ``states`` (all by default): the open ones in queue order, then the ended
        ones, newest first. A queued plan is listed without its steps (SQLite cuts them, so a
        list of long plans is not decoded in Python): ``queue_item`` has the whole request."""
        states = tuple(states or QUEUE_STATES)
        with self._reading() as db:
            rows = db.execute(
                f"SELECT {_QUEUE_LISTED} FROM queue WHERE state IN "
                f"({','.join('?' * len(states))}) ORDER BY "
                "CASE WHEN ended_at IS NULL THEN 0 ELSE 1 END, "
                "CASE WHEN ended_at IS NULL THEN position ELSE -ended_at END, "
                "CASE WHEN ended_at IS NULL THEN id ELSE -id END LIMIT ?",
                (*states, limit)).fetchall()
            return [_queue_dict(row) for row in rows]

    def queue_item(self, item_id: int) -> dict[str, Any]:
        with self._reading() as db:
            return self._queue_item(db, item_id)

    @staticmethod
    def _queue_item(db, item_id: int) -> dict[str, Any]:
        row = db.execute("SELECT * FROM queue WHERE id=?", (item_id,)).fetchone()
        if row is None:
            raise QueueItemNotFound(f"no queue item {item_id}")
        return _queue_dict(row)

    # -- reads -------------------------------------------------------------------------------

    def _require(self, db, run_id: int) -> sqlite3.Row:
        row = db.execute("SELECT * FROM runs WHERE id=?", (run_id,)).fetchone()
        if row is None:
            raise RunNotFound(run_id)
        return row

    @contextmanager
    def _reading(self) -> Iterator[sqlite3.Connection]:
        """The connection for a read: damage the read finds marks the store (StoreDamaged)."""
        with self._lock:
            try:
                yield self._db
            except sqlite3.DatabaseError as exc:
                if not _code(exc).startswith(_DAMAGE):
                    raise
                self.damage = f"{exc}"
                raise StoreDamaged(f"the run store is damaged ({exc}): restore it from a "
                                   "backup") from None

    def keeps_outcome(self, run_id: int) -> bool:
        """Whether the run's outcome is kept here, not yet in the file (a read of the file by
        another connection would not show it)."""
        return self._kept_outcome(run_id) is not None

    def _kept_outcome(self, run_id: int) -> tuple | None:
        return next((item for item in reversed(self._kept)
                     if item[0] == "state" and item[1] == run_id), None)

    def _as_stored(self, run: dict[str, Any]) -> dict[str, Any]:
        """The run with its kept outcome, if it has one (what the store will hold)."""
        kept = self._kept_outcome(run["id"])
        return run if kept is None else run | {"state": kept[2], "reason": kept[3],
                                               "ended_at": kept[4]}

    def get_run(self, run_id: int) -> dict[str, Any]:
        with self._reading() as db:
            row = self._require(db, run_id)
            counts = db.execute(
                "SELECT (SELECT COUNT(*) FROM setpoints WHERE run_id=?) AS setpoints, "
                "(SELECT COUNT(*) FROM samples WHERE run_id=?) AS samples",
                (run_id, run_id)).fetchone()
            run = self._as_stored(_run_dict(row))
        return run | {"n_setpoints": counts["setpoints"], "n_samples": counts["samples"]}

    def get_whole_run(self, run_id: int) -> dict[str, Any]:
        """``get_run``, for what needs all of it (a report, an export): StoreDamaged naming
        the column when one of its row's cannot be read."""
        run = self.get_run(run_id)
        if run.get("damaged"):
            raise StoreDamaged(f"run {run_id} is damaged in the store: {run['damaged']}")
        return run

    def list_runs(self, limit: int = 100, offset: int = 0) -> list[dict[str, Any]]:
        with self._reading() as db:
            rows = db.execute("SELECT * FROM runs ORDER BY id DESC LIMIT ? OFFSET ?",
                              (limit, offset)).fetchall()
            return [self._as_stored(_run_dict(row, with_plan=False)) for row in rows]

    def live_runs(self) -> list[int]:
        """Runs the store holds live (with the kept outcomes: those are over)."""
        with self._reading() as db:
            ids = [row["id"] for row in db.execute(
                f"SELECT id FROM runs WHERE state IN ({','.join('?' * len(LIVE_STATES))})",
                LIVE_STATES)]
            return [i for i in ids if self._kept_outcome(i) is None]

    def setpoints(self, run_id: int) -> list[dict[str, Any]]:
        with self._reading() as db:
            self._require(db, run_id)
            rows = db.execute("SELECT * FROM setpoints WHERE run_id=? ORDER BY id",
                              (run_id,)).fetchall()
        return [_setpoint(row) for row in rows]

    def samples(self, run_id: int) -> list[dict[str, Any]]:
        with self._reading() as db:
            self._require(db, run_id)
            rows = db.execute("SELECT * FROM samples WHERE run_id=? ORDER BY id",
                              (run_id,)).fetchall()
        return [dict(row) | {k: json.loads(row[k]) for k in ("raw", "applied_kpa",
                                                              "measured_kpa")} for row in rows]

    def events(self, run_id: int | None = None, after_id: int = 0,
               limit: int = 1000) -> list[Event]:
        """Events with id > ``after_id``: of all runs, or of one run with the rig-wide events
        (e-stop, clear) that happened during it, i.e. between its first and its latest event."""
        with self._reading() as db:
            if run_id is None:
                rows = db.execute("SELECT * FROM events WHERE id>? ORDER BY id LIMIT ?",
                                  (after_id, limit)).fetchall()
            else:
                rows = db.execute(
                    "SELECT * FROM events WHERE id>? AND (run_id=? OR (run_id IS NULL AND id "
                    "BETWEEN (SELECT MIN(id) FROM events WHERE run_id=?) AND (SELECT MAX(id) "
                    "FROM events WHERE run_id=?))) ORDER BY id LIMIT ?",
                    (after_id, run_id, run_id, run_id, limit)).fetchall()
        return [Event(row["id"], row["run_id"], row["kind"], json.loads(row["data"]),
                      row["t_wall"]) for row in rows]

    # -- export ------------------------------------------------------------------------------

    def export_json(self, run_id: int) -> dict[str, Any]:
        """The whole run as one document: run, plan, setpoints, samples, events."""
        run = self.get_whole_run(run_id)
        return {"run": run, "setpoints": self.setpoints(run_id), "samples": self.samples(run_id),
                "events": [e.__dict__ for e in self.events(run_id)]}

    def export_csv(self, run_id: int) -> str:
        """One row per applied setpoint, with the mean digitizer sample of that step if any."""
        samples: dict[int, list[dict]] = {}
        for sample in self.samples(run_id):
            samples.setdefault(sample["step"], []).append(sample)
        out = io.StringIO()
        writer = csv.writer(out)
        setpoints = self.setpoints(run_id)
        channels = list(setpoints[0]["pressures_kpa"]) if setpoints else []
        writer.writerow(["run_id", "step", "waypoint", *(f"{c}{ALIAS_SUFFIX}" for c in channels),
                         "t_wall", "measured_x_m", "measured_y_m", "measured_z_m",
                         "sample_source"])
        for sp in setpoints:
            step_samples = samples.get(sp["step"], [])
            if step_samples:
                measured = [sum(s[k] for s in step_samples) / len(step_samples)
                            for k in ("x_m", "y_m", "z_m")]
                source = step_samples[-1]["source"]
            else:
                measured, source = ["", "", ""], ""
            writer.writerow([run_id, sp["step"], sp["waypoint"],
                             *(sp["pressures_kpa"].get(c, "") for c in channels), sp["t_wall"],
                             *measured, source])
        return out.getvalue()


def _setpoint(row: sqlite3.Row) -> dict[str, Any]:
    """A setpoint's row as a dict: ``pressures_kpa`` {channel: kPa}, and beside it the
    generated ``<channel>_kpa`` aliases (what the readers of the first waves read)."""
    pressures = json.loads(row["pressures_kpa"])
    return dict(row) | {"applied": json.loads(row["applied"]), "pressures_kpa": pressures,
                        **pressure_aliases(pressures)}


def _statements(script: str) -> list[str]:
    """Split a schema script at the ends of its statements (``sqlite3.complete_statement``)."""
    out, current = [], ""
    for line in script.splitlines(keepends=True):
        current += line
        if sqlite3.complete_statement(current):
            out.append(current.strip())
            current = ""
    if current.strip():
        raise ValueError(f"incomplete SQL statement: {current.strip()[:60]!r}")
    return [s for s in out if s.rstrip(";").strip()]


def _code(exc: sqlite3.Error) -> str:
    return getattr(exc, "sqlite_errorname", None) or type(exc).__name__


_QUEUE_LISTED = ("id, position, kind, json_remove(request, '$.plan.steps') AS request, label, "
                 "meta, state, run_id, reason, created_at, started_at, ended_at")


def _queue_dict(row: sqlite3.Row) -> dict[str, Any]:
    item = dict(row)
    item.pop("position")
    for column in ("request", "meta"):
        try:
            item[column] = json.loads(item[column])
        except (ValueError, TypeError, RecursionError):
            item[column] = {}
            item["damaged"] = f"its {column} is not JSON"
    return item


def _run_dict(row: sqlite3.Row, with_plan: bool = True) -> dict[str, Any]:
    """A run's row as a dict; a JSON column that cannot be read is empty and ``damaged``
    names it (one bad row must not take the whole list with it)."""
    run = dict(row)
    damaged = []
    for column in ("meta", "controller") + (("plan",) if with_plan else ()):
        try:
            run[column] = json.loads(run[column])
        except (ValueError, TypeError, RecursionError) as exc:
            run[column] = {}
            damaged.append(f"its {column} is not JSON ({str(exc)[:80]})")
    if not with_plan:
        run.pop("plan")
    if damaged:
        run["damaged"] = "; ".join(damaged)
    return run
