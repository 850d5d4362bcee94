"""Processes the service hands its CPU work to, so that its own interpreter, whose lock the
event loop and the e-stop need, stays free: plans (``planning``), exports and reports
(``reading``).

A ``WorkerPool`` spawns its processes at start (they load while the service starts), each
with a pipe of its own: the calling thread writes the call and reads the answer itself, with
no thread of the service's in between (a ``ProcessPoolExecutor``'s manager and feeder threads
each took the interpreter lock once more per call, and on a busy machine each hand-over waited
its turn: 1-1.5 ms at p50 and 4-18 ms at p90 more than a bare pipe, at load 14). Workers run
at nice +5, end with the service even when it is killed, and one that dies is replaced (its
call raises ``WorkerDied``: HTTP 503, retry). ``workers=0`` runs every call in the calling
thread (in-process test clients, scripts).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import pickle
import queue
import threading
import time

log = logging.getLogger("br2lab.service")

WORKER_NICE = 5

_state = None
"""What the worker's ``setup`` made (its planners, its store): the first argument of each call."""


class WorkerDied(RuntimeError):
    """A worker died during the call (it is restarted): HTTP 503, retry."""


def _serve(conn, service_pid: int, setup, setup_args: tuple) -> None:
    """A worker: set up, then answer what comes down the pipe, one call at a time, until the
    pipe closes."""
    global _state
    threading.Thread(target=_exit_with, args=(service_pid,), daemon=True,
                     name="br2lab-worker-parent").start()
    _state = setup(*setup_args)
    os.nice(WORKER_NICE)              # after loading: a busy machine does not slow the start
    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):
            return
        conn.send(_answer(fn, args))


def _answer(fn, args) -> tuple[str, object]:
    try:
        return "ok", fn(_state, *args)
    except Exception as exc:  # noqa: BLE001 - raised again in the service, as it is if it can
        try:
            pickle.loads(pickle.dumps(exc))
            return "raise", exc
        except Exception:  # noqa: BLE001 - an exception that does not pickle: its words
            return "raise", RuntimeError(f"{type(exc).__name__}: {exc}")


def _exit_with(service_pid: int) -> None:
    """End this worker once the service is gone (killed, it never says so). The service's pid
    comes from the service: it may have died while this worker was still importing."""
    while os.getppid() == service_pid:
        time.sleep(0.5)
    os._exit(0)


class _Worker:
    """One process and the pipe to it."""

    def __init__(self, name: str, setup, setup_args: tuple):
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_serve, args=(child, os.getpid(), setup, setup_args),
                                   name=name, daemon=True)
        self.process.start()
        child.close()

    def call(self, fn, args):
        self.conn.send((fn, args))
        return self.conn.recv()

    def stop(self) -> None:
        if self.process.is_alive():
            self.process.terminate()
        self.process.join(10)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(10)
        self.conn.close()


class WorkerPool:
    """``workers`` processes made by ``setup(*setup_args)``; ``call(fn, *args)`` runs
    ``fn(state, *args)`` on a free one (waiting for one: the service's admission bounds how
    many ask at once) and returns its value or raises its exception."""

    def __init__(self, name: str, setup, setup_args: tuple, workers: int):
        self.name, self.workers = name, workers
        self._spec = (setup, setup_args)
        self._local = setup(*setup_args) if workers == 0 else None
        self._idle: queue.SimpleQueue[_Worker] = queue.SimpleQueue()
        self._all: list[_Worker] = []
        self._lock = threading.Lock()
        self._closed = False
        for _ in range(workers):
            self._add_worker()

    def _add_worker(self) -> None:
        with self._lock:
            if self._closed:
                return
            worker = _Worker(f"br2lab-{self.name}", *self._spec)
            self._all.append(worker)
        self._idle.put(worker)

    def call(self, fn, *args):
        if self.workers == 0:
            return fn(self._local, *args)
        worker = self._idle.get()
        try:
            kind, value = worker.call(fn, args)
        except (EOFError, OSError):          # it died (killed, out of memory): a new one
            log.error("a %s worker died; starting a new one", self.name)
            with self._lock:
                if worker in self._all:
                    self._all.remove(worker)
            worker.stop()
            self._add_worker()
            raise WorkerDied(f"a {self.name} worker died and was restarted; retry") from None
        self._idle.put(worker)
        if kind == "raise":
            raise value
        return value

    def close(self) -> None:
        """Stop the workers and wait for them (without waiting, the interpreter's exit can
        come first and leave them running)."""
        with self._lock:
            self._closed = True
            workers, self._all = self._all, []
        for worker in workers:
            worker.stop()
