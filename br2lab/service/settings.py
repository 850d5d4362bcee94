"""Service settings: typed, read once at the edge (``Settings.from_env``), injected into the app.

Tests build ``Settings(...)`` directly and pass it to ``create_app``; nothing reads the
environment at import time.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from br2lab.resources import WEB_DIR, FileRefused, read_regular_file
from br2lab.runs.store import TOKEN_FILE

LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")
"""Host names every service accepts (TrustedHost); ``--allowed-host`` adds more."""

def new_token() -> str:
    return secrets.token_urlsafe(24)


MAX_TOKEN_BYTES = 4096


def token_in(folder: Path, *, rotate: bool = False) -> str:
    """The data folder's token, made (mode 0600) when missing, when ``rotate`` or when the file
    could have been read by others (group or world bits set: it is no secret any more), and
    when it is not a regular file of its own (a link may point at a file others write, a
    FIFO would hold the start for ever): a file there is read only as ``read_regular_file``
    reads, and replaced otherwise."""
    path = Path(folder) / TOKEN_FILE
    try:
        text, info = read_regular_file(path, limit=MAX_TOKEN_BYTES)
        loose = info.st_mode & 0o077
        token = text.decode("utf-8", "replace").strip()
    except (FileNotFoundError, FileRefused):
        loose, token = 0, ""
    if token and not rotate and not loose:
        return token
    token = new_token()
    tmp = path.with_name(f".{TOKEN_FILE}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    os.replace(tmp, path)
    return token


@dataclass(frozen=True)
class Limits:
    """What the service takes at once. Every limit answers a clear 4xx/503 naming it; the
    e-stop passes all of them (``guard.Admission`` admits it first)."""

    max_body_bytes: int = 1 << 20
    """Request bodies larger than this are refused with 413."""
    max_plan_steps: int = 10_000
    """Steps of a plan handed in with ``POST /runs {plan}`` (the 1 MiB body holds ~7 000)."""
    planning: int = 2
    """Plans (and workspaces, adopted plans) computed at once; more wait in ``planning_queue``."""
    planning_queue: int = 64
    reading: int = 2
    """Exports, reports and runs read at once; more wait in ``reading_queue``."""
    reading_queue: int = 16
    fitting: int = 1
    """Model fits (``POST /models``, seconds on a planning worker each) at once; more wait in
    ``fitting_queue`` (none by default: a fit is a 503 while another runs, so fits never fill
    the workers' queue ahead of plans)."""
    fitting_queue: int = 0
    queue_wait_s: float = 20.0
    """A request waits at most this for its turn, then gets 503."""
    refusal_hold_s: float = 0.5
    """A request a bound refuses (planning, reading, fits, streams) gets its 503 no sooner
    than this after it came: a client retrying at once, as a flood does, asks twice a second,
    not hundreds of times, on the event loop the e-stop's connection shares. (At most
    ``in_flight`` are held; past that the 503 is at once.)"""
    streams: int = 32
    """Event streams open at once (503 beyond)."""
    in_flight: int = 256
    """Requests being handled at once, queued ones included (503 beyond)."""
    max_connections: int = 8192
    """Open connections; past it the longest-idle ones are closed, so a new one (an e-stop)
    always gets in. Lowered to fit the process's file-descriptor limit at start."""
    request_timeout_s: float = 10.0
    """A connection must deliver a whole request within this of opening (or of its previous
    response), or it is closed: held and trickling connections do not pile up."""
    keep_alive_s: int = 5
    """Idle time after a response before the connection is closed (uvicorn's own timer)."""

    def __post_init__(self) -> None:
        for name in ("max_body_bytes", "max_plan_steps", "planning", "reading", "fitting",
                     "streams", "in_flight", "keep_alive_s"):
            if not getattr(self, name) >= 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.max_connections < self.in_flight + 64:
            raise ValueError(f"max_connections must be >= in_flight + 64 = {self.in_flight + 64}"
                             f" (room for idle ones and the e-stop), got {self.max_connections}")
        if not (0 < self.request_timeout_s <= 600 and 0 < self.queue_wait_s <= 600):
            raise ValueError("request_timeout_s and queue_wait_s must be in (0, 600] s")
        if not 0 <= self.refusal_hold_s <= 10:
            raise ValueError(f"refusal_hold_s must be in [0, 10] s, got {self.refusal_hold_s}")


@dataclass(frozen=True)
class Settings:
    rig_path: str | None = None
    """Rig file (TOML); None is the simulated rig."""
    data_dir: Path | None = None
    """Folder of the run store (``runs.sqlite3``); None is br2lab's default data folder."""
    token: str = field(default_factory=new_token)
    """Token that routes which move the arm or change state require (generated if not given)."""
    model: str | None = None
    """The rod model in use: a model name or file; None is the arm's nominal model."""
    arm: str | None = None
    """The arm (a name under arms/ or an arm file): the model must be of it; None is the
    model's own arm (the BR²'s for the nominal model)."""
    policy: str | None = None
    """Default policy; None is the shipped default."""
    force_policy: bool = False
    """Accept a policy trained on other rod parameters (its card's model hash differs)."""
    web_dir: Path = WEB_DIR
    synchronous: str = "FULL"
    """SQLite ``synchronous`` of the run store: FULL survives power cuts, NORMAL a crash."""
    host: str = "127.0.0.1"
    """The address the service is bound to (a Host it accepts unless it is a wildcard)."""
    allowed_hosts: tuple[str, ...] = ()
    """Host names accepted besides ``LOCAL_HOSTS`` and ``host`` (``--allowed-host``)."""
    limits: Limits = field(default_factory=Limits)
    plan_workers: int = 0
    """Worker processes that compute plans (``br2lab serve``: ``Limits.planning``); 0 plans in
    the request's own thread (in-process test clients)."""

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, **overrides) -> Settings:
        """Settings from ``BR2LAB_RIG``, ``BR2LAB_DATA_DIR``, ``BR2LAB_TOKEN``, ``BR2LAB_MODEL``,
        ``BR2LAB_ARM``, ``BR2LAB_POLICY``, ``BR2LAB_SYNCHRONOUS``; keyword overrides (from the
        command line) win."""
        env = os.environ if environ is None else environ
        values: dict = {}
        if env.get("BR2LAB_RIG"):
            values["rig_path"] = env["BR2LAB_RIG"]
        if env.get("BR2LAB_DATA_DIR"):
            values["data_dir"] = Path(env["BR2LAB_DATA_DIR"])
        if env.get("BR2LAB_TOKEN"):
            values["token"] = env["BR2LAB_TOKEN"]
        if env.get("BR2LAB_MODEL"):
            values["model"] = env["BR2LAB_MODEL"]
        if env.get("BR2LAB_ARM"):
            values["arm"] = env["BR2LAB_ARM"]
        if env.get("BR2LAB_POLICY"):
            values["policy"] = env["BR2LAB_POLICY"]
        if env.get("BR2LAB_SYNCHRONOUS"):
            values["synchronous"] = env["BR2LAB_SYNCHRONOUS"].upper()
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    def __post_init__(self) -> None:
        if self.synchronous not in ("FULL", "NORMAL"):
            raise ValueError(f"synchronous must be FULL or NORMAL, got {self.synchronous!r}")

    def folder(self) -> Path:
        """The data folder: run store, token, lock, fitted models."""
        from br2lab.runs.store import default_data_dir

        return Path(self.data_dir) if self.data_dir else default_data_dir()

    def model_dirs(self) -> list[Path]:
        """Where model names are looked up: the models fitted by this service (``models/`` in
        the data folder), then ``$BR2LAB_MODEL_DIR`` and the shipped ones."""
        from br2lab.physics.modelfile import model_dirs

        return [self.folder() / "models", *model_dirs()]

    def db_path(self) -> Path:
        return self.folder() / "runs.sqlite3"

    def trusted_hosts(self) -> list[str]:
        """Host header values accepted: local names, the bound address, ``allowed_hosts``."""
        hosts = list(LOCAL_HOSTS) + list(self.allowed_hosts)
        if self.host not in ("0.0.0.0", "::", ""):
            hosts.append(self.host)
        return sorted({f"[{h}]" if ":" in h and not h.startswith("[") else h.lower()
                       for h in hosts})
