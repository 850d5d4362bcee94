"""Where the service's exports and reports are made: in worker processes that read the run store
themselves (read only: SQLite in WAL mode lets them read beside the service's writes).

An HDF5 export of a 2 400-setpoint run is about 100 ms of Python (every stored row decoded,
then h5py's datasets built), a JSON export or ten reports about as much; in the service's
interpreter a few clients of them held its lock 87 % of the time, and the e-stop waited for it
(90-100 ms at p99, ``bench/estop_second_wave.py``). Here they hold another interpreter's: the
service only passes on the bytes (or, for a report, the small dict it completes with the fits
and load estimates, which come from the model files and the planning workers).

Model files dropped into a model folder are read and parsed here too (``read_model_files``): a
file of junk or of the most residuals a fit has is milliseconds to tens of them of parsing,
and ``GET /models`` takes no token; so nothing a user copies into ``models/`` is opened in the
service's interpreter once it serves (``Lab.shelf``).

Every function takes the store first (``WorkerPool`` hands it the worker's own); with
``workers=0`` they run in the calling thread on the service's store (in-process test clients),
as they do for a run whose outcome the service's store keeps because its disk is full (a
worker reading the file would show the run still live).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from br2lab.runs.store import RunStore
from br2lab.service.workers import WorkerPool

_dumps = json.JSONEncoder(ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode


def _open_store(path: str) -> RunStore:
    import br2lab.runs.export  # noqa: F401 - loaded now (h5py), not at the first export
    import br2lab.runs.report  # noqa: F401

    return RunStore(Path(path), read_only=True)


def _the_store(store: RunStore) -> RunStore:
    return store


def _run_json(store: RunStore, run_id: int) -> bytes:
    """GET /runs/{id}: the run with its plan (thousands of steps for a long one)."""
    return _dumps(store.get_run(run_id)).encode()


def _export_json(store: RunStore, run_id: int) -> bytes:
    from br2lab.runs.export import export_json

    return _dumps(export_json(store.export_json(run_id))).encode()


def _export_csv(store: RunStore, run_id: int) -> str:
    from br2lab.runs.export import export_csv

    return export_csv(store.export_csv(run_id))


def _export_hdf5(store: RunStore, run_id: int) -> bytes:
    """The run's HDF5 file, its report (Table II, or a session's points) inside."""
    from br2lab.runs.export import export_hdf5 as to_hdf5
    from br2lab.runs.report import build_report

    document = store.export_json(run_id)
    return to_hdf5(document, build_report(document["run"], document["setpoints"],
                                          document["samples"]))


def _reports(store: RunStore, run_ids: list[int]) -> list[tuple[dict, dict, Any]]:
    """Per run: (the run, its Table II, and the setpoints and samples of a finished load
    estimate, which the service fits, or None)."""
    from br2lab.runs.report import build_report

    out = []
    for run_id in run_ids:
        run = store.get_whole_run(run_id)      # StoreDamaged for a row that cannot be read
        setpoints, samples = store.setpoints(run_id), store.samples(run_id)
        records = (setpoints, samples) if (
            run.get("kind") == "load_estimate" and run["state"] == "done") else None
        out.append((run, build_report(run, setpoints, samples), records))
    return out


def _read_model_files(store: RunStore, requests: list[tuple[str, bool]]) -> list:
    from br2lab.physics.modelfile import read_model_files

    return read_model_files(requests)


class Reading:
    """Reads of the store that cost CPU, on ``workers`` processes of their own (0: here)."""

    def __init__(self, store: RunStore, workers: int):
        self._store = store
        self._pool = (WorkerPool("reading", _open_store, (str(store.path),), workers)
                      if workers else WorkerPool("reading", _the_store, (store,), 0))

    def _call(self, fn, run_ids: list[int], *args):
        if any(self._store.keeps_outcome(run_id) for run_id in run_ids):
            return fn(self._store, *args)       # the outcome is only here until it is written
        return self._pool.call(fn, *args)

    def run_json(self, run_id: int) -> bytes:
        return self._call(_run_json, [run_id], run_id)

    def export_json(self, run_id: int) -> bytes:
        return self._call(_export_json, [run_id], run_id)

    def export_csv(self, run_id: int) -> str:
        return self._call(_export_csv, [run_id], run_id)

    def export_hdf5(self, run_id: int) -> bytes:
        return self._call(_export_hdf5, [run_id], run_id)

    def reports(self, run_ids: list[int]) -> list[tuple[dict, dict, Any]]:
        """Per run: (the run, its Table II, a finished load estimate's setpoints and samples or
        None), in one call (a worker at nice +5 on a busy machine waits for its turn at each)."""
        return self._call(_reports, run_ids, list(run_ids))

    def read_model_files(self, requests: list[tuple[str, bool]]) -> list:
        """``br2lab.physics.modelfile.read_model_files`` here (a ``Shelf``'s ``read``): each
        file opened, capped, parsed and validated in a worker, never in the service."""
        return self._pool.call(_read_model_files, list(requests))

    def close(self) -> None:
        self._pool.close()
