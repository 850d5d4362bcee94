"""A run as one HDF5 file (h5py), for labs that keep their data that way.

Everything ``RunStore.export_json`` holds, in arrays a reader opens without br2lab::

    /                attributes: the run (id, label, kind, state, reason, load_g, policy,
                     method, settle_s, times) and, as JSON text, meta, controller and plan
    /setpoints       step, waypoint, plan_step (-1: none), kind, kpa (N, 3: bend, rot1, rot2),
                     applied_kpa (N, 3: what the bridge applied), t_mono, t_wall
    /samples         step, waypoint, tip_m (M, 3), source, n_averaged, applied_kpa and
                     measured_kpa (M, 3; NaN where not reported), t_mono, t_wall, and the raw
                     samples averaged: raw_m (K, 3) with raw_first (M,) and raw_count (M,)
    /events          id, kind, data (JSON text), t_wall

Pressures in kPa, positions in metres, times in seconds (``t_wall`` since the epoch). Every
export, JSON, CSV or HDF5, carries its ``format`` (``FORMAT``, docs/formats.md) and the
version of br2lab that wrote it.
"""

from __future__ import annotations

import io
import json
from typing import Any

import h5py
import numpy as np

from br2lab import __version__
from br2lab.units import ACTUATORS

FORMAT = "br2lab-run/2"
"""The exports' format: 2 since 0.3.0 (the version of br2lab in each, the CSV's ``#`` lines)."""


def export_json(document: dict[str, Any]) -> dict[str, Any]:
    """``RunStore.export_json(run_id)`` as served: its format and br2lab's version first."""
    return {"format": FORMAT, "br2lab": __version__, **document}


def export_csv(table: str) -> str:
    """``RunStore.export_csv(run_id)`` as served: ``# key: value`` lines first, as reports."""
    return f"# format: {FORMAT}\n# br2lab: {__version__}\n{table}"


def _kpa(rows: list[dict], key: str | None = None) -> np.ndarray:
    out = np.full((len(rows), 3), np.nan)
    for i, row in enumerate(rows):
        values = row if key is None else row.get(key) or {}
        for j, name in enumerate(ACTUATORS):
            v = values.get(f"{name}_kpa", values.get(name)) if key is None else values.get(name)
            if v is not None:
                out[i, j] = float(v)
    return out


def _str(value) -> str:
    """Text HDF5 can hold: its strings end at a NUL, so each NUL is kept as U+FFFD (a label or
    an e-stop reason may carry one; the JSON export keeps it exactly)."""
    return str(value).replace("\x00", "\ufffd")


def _text(values: list[str]) -> np.ndarray:
    return np.array([_str(v) for v in values], dtype=h5py.string_dtype())


def export_hdf5(document: dict[str, Any]) -> bytes:
    """``document`` is ``RunStore.export_json(run_id)``; returns the HDF5 file's bytes."""
    run, setpoints, samples = document["run"], document["setpoints"], document["samples"]
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["br2lab"] = __version__
        for key in ("id", "label", "kind", "state", "reason", "load_g", "policy", "method",
                    "settle_s", "created_at", "started_at", "ended_at"):
            value = run.get(key)
            f.attrs[key] = np.nan if value is None else _str(value) if isinstance(value, str) \
                else value
        for key in ("meta", "controller", "plan"):
            f.attrs[key] = json.dumps(run.get(key, {}))

        sp = f.create_group("setpoints")
        sp["step"] = np.array([s["step"] for s in setpoints], dtype=np.int64)
        sp["waypoint"] = np.array([s["waypoint"] for s in setpoints], dtype=np.int64)
        sp["plan_step"] = np.array([-1 if s.get("plan_step") is None else s["plan_step"]
                                    for s in setpoints], dtype=np.int64)
        sp["kind"] = _text([s.get("kind", "move") for s in setpoints])
        sp["kpa"] = _kpa(setpoints).reshape(-1, 3)
        sp["applied_kpa"] = _kpa([s.get("applied", {}) for s in setpoints],
                                 "applied_kpa").reshape(-1, 3)
        sp["t_mono"] = np.array([s["t_mono"] for s in setpoints], dtype=float)
        sp["t_wall"] = np.array([s["t_wall"] for s in setpoints], dtype=float)

        sa = f.create_group("samples")
        sa["step"] = np.array([s["step"] for s in samples], dtype=np.int64)
        sa["waypoint"] = np.array([s["waypoint"] for s in samples], dtype=np.int64)
        sa["tip_m"] = np.array([[s["x_m"], s["y_m"], s["z_m"]] for s in samples],
                               dtype=float).reshape(-1, 3)
        sa["source"] = _text([s["source"] for s in samples])
        sa["n_averaged"] = np.array([s["n_averaged"] for s in samples], dtype=np.int64)
        sa["applied_kpa"] = _kpa(samples, "applied_kpa").reshape(-1, 3)
        sa["measured_kpa"] = _kpa(samples, "measured_kpa").reshape(-1, 3)
        sa["t_mono"] = np.array([s["t_mono"] for s in samples], dtype=float)
        sa["t_wall"] = np.array([s["t_wall"] for s in samples], dtype=float)
        raw = [np.asarray(s.get("raw") or [], dtype=float).reshape(-1, 3) for s in samples]
        counts = np.array([len(r) for r in raw], dtype=np.int64)
        sa["raw_count"] = counts
        sa["raw_first"] = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) \
            if len(counts) else np.zeros(0, dtype=np.int64)
        sa["raw_m"] = np.concatenate(raw) if raw else np.zeros((0, 3))

        ev = f.create_group("events")
        events = document["events"]
        ev["id"] = np.array([e["id"] for e in events], dtype=np.int64)
        ev["kind"] = _text([e["kind"] for e in events])
        ev["data"] = _text([json.dumps(e["data"]) for e in events])
        ev["t_wall"] = np.array([e["t_wall"] for e in events], dtype=float)
    return buffer.getvalue()
