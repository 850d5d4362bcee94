"""A run as one HDF5 file (h5py), for labs that keep their data that way.

Everything ``RunStore.export_json`` holds, in arrays a reader opens without br2lab::

    /                attributes: the run (id, label, kind, state, reason, load_g, policy,
                     method, settle_s, times) and, as JSON text, meta, controller and plan
    /setpoints       step, waypoint, plan_step (-1: none), kind, kpa (N, C: the run's
                     channels in its arm's order, named in ``columns``; the BR²'s bend, rot1,
                     rot2), applied_kpa (N, C: what the bridge applied), t_mono, t_wall
    /samples         step, waypoint, tip_m (M, 3), source, n_averaged, applied_kpa and
                     measured_kpa (M, C; NaN where not reported), t_mono, t_wall, and the raw
                     samples averaged: raw_m (K, 3) with raw_first (M,) and raw_count (M,)
    /events          id, kind, data (JSON text), t_wall

Pressures in kPa, positions in metres, times in seconds (``t_wall`` since the epoch). Every
export, JSON, CSV or HDF5, carries its ``format`` (``FORMAT``, docs/formats.md) and the
version of br2lab that wrote it.

The HDF5 file also describes itself, in NeXus's words, for a reader with h5py alone: every
dataset has ``units`` (``UNITS``) and a ``long_name``, an (N, 3) one its ``columns``, a time
its ``epoch``, a tip its ``frame``; the root is an ``NXroot`` whose ``default`` is ``/entry``
(``NXentry``: ``program_name`` with its version, ``start_time``/``end_time``, the run's
``title``), whose ``data`` (``NXdata``) plots the measured tip against the step (``signal``,
``axes``; links to ``/samples``), whose ``setpoints`` (``NXdata``) plots the commanded
pressures, and whose ``report`` (``NXcollection``) is the run's report (``br2lab.runs.report``):
per waypoint the SI columns and the planned ``pressures_kpa`` (N, C) as datasets, the whole
report as JSON text; and whose
``provenance`` (``NXcollection``) names br2lab's version, the rig, bridge and its calibration,
the model, lattice and policy with their hashes, and the digitizer.
"""

from __future__ import annotations

import io
import json
from typing import Any

import h5py
import numpy as np

from br2lab import __version__
from br2lab.runs.report import pressures_of, run_channels

FORMAT = "br2lab-run/2"
"""The exports' format: 2 since 0.3.0 (the version of br2lab in each, the CSV's ``#`` lines)."""

XYZ = "x, y, z"
PRESSURES = "the run's channels"
"""``columns`` of a pressure dataset: the file names them (``_describe``), per run."""
EPOCH = "1970-01-01T00:00:00Z (Unix time, the host's clock)"
MONOTONIC = "the host's monotonic clock (only differences mean anything)"
UNITS: dict[str, tuple[str, str, str | None]] = {
    # dataset name: (units, long name, columns of an (N, 3) or (N, C) one)
    "step": ("", "the run's step (from 0)", None),
    "waypoint": ("", "the waypoint (or designed pose) of the step (from 0)", None),
    "plan_step": ("", "the plan's step the setpoint carries out (-1: none, a correction)", None),
    "kind": ("", "move, vent, hold, approach, correction, calibration, probe", None),
    "kpa": ("kPa", "commanded pressure", PRESSURES),
    "applied_kpa": ("kPa", "pressure the bridge applied", PRESSURES),
    "measured_kpa": ("kPa", "pressure the regulators reported (NaN: none)", PRESSURES),
    "tip_m": ("m", "measured tip, averaged", XYZ),
    "raw_m": ("m", "raw digitizer samples (rows raw_first .. raw_first + raw_count)", XYZ),
    "raw_first": ("", "first row of the sample's raw readings in raw_m", None),
    "raw_count": ("", "raw readings averaged into the sample", None),
    "n_averaged": ("", "readings averaged into the sample", None),
    "source": ("", "where the tip came from (sim, microscribe, manual)", None),
    "t_mono": ("s", "time, monotonic", None),
    "t_wall": ("s", "time, wall clock", None),
    "id": ("", "event id", None),
    "data": ("", "the event's data, JSON text", None),
}
"""What each dataset of the file holds, in its attributes."""
REPORT_COLUMNS = ("target_m", "predicted_tip_m", "predicted_error_m", "measured_tip_m",
                  "measured_error_m", "measured_vs_predicted_m", "open_loop_error_m",
                  "nearest_distance_m")
"""The report's per-waypoint lengths kept as datasets of ``/entry/report`` (all of it, the
errors after each correction too, is in its ``json`` attribute)."""


def export_json(document: dict[str, Any]) -> dict[str, Any]:
    """``RunStore.export_json(run_id)`` as served: its format and br2lab's version first."""
    return {"format": FORMAT, "br2lab": __version__, **document}


def export_csv(table: str) -> str:
    """``RunStore.export_csv(run_id)`` as served: ``# key: value`` lines first, as reports."""
    return f"# format: {FORMAT}\n# br2lab: {__version__}\n{table}"


def _kpa(values: list[dict], channels: tuple[str, ...]) -> np.ndarray:
    """(N, C) pressures from ``{channel: kPa}`` dicts; NaN where a channel is not given."""
    out = np.full((len(values), len(channels)), np.nan)
    for i, kpa in enumerate(values):
        for j, name in enumerate(channels):
            if (kpa or {}).get(name) is not None:
                out[i, j] = float(kpa[name])
    return out


def _str(value) -> str:
    """Text HDF5 can hold: its strings end at a NUL, so each NUL is kept as U+FFFD (a label or
    an e-stop reason may carry one; the JSON export keeps it exactly)."""
    return str(value).replace("\x00", "\ufffd")


def _text(values: list[str]) -> np.ndarray:
    return np.array([_str(v) for v in values], dtype=h5py.string_dtype())


def _describe(group: h5py.Group, channels: tuple[str, ...]) -> None:
    """Each dataset's ``units``, ``long_name``, ``columns``, ``epoch`` and ``frame``."""
    for name, dataset in group.items():
        units, long_name, columns = UNITS[name]
        dataset.attrs["units"] = units
        dataset.attrs["long_name"] = long_name
        if columns:
            dataset.attrs["columns"] = ", ".join(channels) if columns == PRESSURES else columns
        if name == "t_wall":
            dataset.attrs["epoch"] = EPOCH
        if name == "t_mono":
            dataset.attrs["epoch"] = MONOTONIC
        if name in ("tip_m", "raw_m"):
            dataset.attrs["frame"] = "the arm's base frame (Z up, metres)"


def _provenance(entry: h5py.Group, run: dict[str, Any], samples: list[dict]) -> None:
    """Where the numbers came from, as the run recorded it, in attributes of their own (not
    only inside the ``plan`` and ``meta`` JSON text): br2lab's version, the rig and bridge,
    the model, lattice and policy by name and hash, the digitizer's sources."""
    group = entry.create_group("provenance")
    group.attrs["NX_class"] = "NXcollection"
    plan, meta = run.get("plan") or {}, run.get("meta") or {}
    values = {"br2lab": __version__, "rig": meta.get("rig"), "bridge": meta.get("bridge"),
              "bridge_calibration": meta.get("cal_id"),
              "model_hash": plan.get("model_hash") or meta.get("model_hash"),
              "lattice_hash": plan.get("lattice_hash"), "method": run.get("method"),
              "policy": run.get("policy"),
              "policy_hash": plan.get("policy_hash") or meta.get("policy_hash"),
              "digitizer": ", ".join(sorted({str(s["source"]) for s in samples}))}
    for key, value in values.items():
        group.attrs[key] = _str(value or "")


def _entry(f: h5py.File, run: dict[str, Any], report: dict[str, Any] | None,
           samples: list[dict], channels: tuple[str, ...]) -> None:
    """The NeXus view of the run: /entry with its default plot, the setpoints and the report."""
    f.attrs["NX_class"] = "NXroot"
    f.attrs["default"] = "entry"
    f.attrs["creator"] = f"br2lab {__version__}"
    entry = f.create_group("entry")
    entry.attrs["NX_class"] = "NXentry"
    entry.attrs["default"] = "data"
    entry["title"] = _str(f"run {run['id']} ({run.get('kind', '')}): {run.get('label', '')}")
    entry["program_name"] = "br2lab"
    entry["program_name"].attrs["version"] = __version__
    entry["definition"] = FORMAT
    for key, name in (("started_at", "start_time"), ("ended_at", "end_time")):
        if run.get(key) is not None:
            entry[name] = _str(run[key])
    for name, source, signal, axes in (("data", "samples", "tip_m", "step"),
                                       ("setpoints", "setpoints", "kpa", "step")):
        data = entry.create_group(name)
        data.attrs["NX_class"] = "NXdata"
        data.attrs["signal"] = signal
        data.attrs["axes"] = [axes, "."]            # rows by step, the columns named
        data.attrs[f"{axes}_indices"] = 0
        data[signal] = f[f"{source}/{signal}"]      # hard links: one copy of the data
        data[axes] = f[f"{source}/{axes}"]
    _provenance(entry, run, samples)
    if report is None:
        return
    group = entry.create_group("report")
    group.attrs["NX_class"] = "NXcollection"
    group.attrs["json"] = _str(json.dumps(report))
    rows = report.get("waypoints") or []
    for key in REPORT_COLUMNS:
        values = [r.get(key) for r in rows]
        known = next((v for v in values if v is not None), None)
        if known is None:
            continue
        blank = np.full(np.shape(known), np.nan)
        group[key] = np.array([blank if v is None else v for v in values], dtype=float)
        group[key].attrs["units"] = "m"
        if group[key].ndim == 2:
            group[key].attrs["columns"] = XYZ
            group[key].attrs["frame"] = "the arm's base frame (Z up, metres)"
    if rows:
        group["pressures_kpa"] = _kpa([r["pressures_kpa"] for r in rows], channels)
        group["pressures_kpa"].attrs["units"] = "kPa"
        group["pressures_kpa"].attrs["columns"] = ", ".join(channels)
        group["pressures_kpa"].attrs["long_name"] = "planned pressure at the waypoint"
        group["number"] = np.array([r["number"] for r in rows], dtype=np.int64)
        group["number"].attrs["units"] = ""
        group["number"].attrs["long_name"] = "waypoint, as the paper counts them (from 1)"


def export_hdf5(document: dict[str, Any], report: dict[str, Any] | None = None) -> bytes:
    """``document`` is ``RunStore.export_json(run_id)``, ``report`` the run's
    (``br2lab.runs.report.build_report``; None: none in the file); the HDF5 file's bytes."""
    run, setpoints, samples = document["run"], document["setpoints"], document["samples"]
    channels = run_channels(run.get("plan") or {}, setpoints)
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
        sp["kpa"] = _kpa([pressures_of(s) for s in setpoints], channels)
        sp["applied_kpa"] = _kpa([(s.get("applied") or {}).get("applied_kpa")
                                  for s in setpoints], channels)
        sp["t_mono"] = np.array([s["t_mono"] for s in setpoints], dtype=float)
        sp["t_wall"] = np.array([s["t_wall"] for s in setpoints], dtype=float)

        sa = f.create_group("samples")
        sa["step"] = np.array([s["step"] for s in samples], dtype=np.int64)
        sa["waypoint"] = np.array([s["waypoint"] for s in samples], dtype=np.int64)
        sa["tip_m"] = np.array([[s["x_m"], s["y_m"], s["z_m"]] for s in samples],
                               dtype=float).reshape(-1, 3)
        sa["source"] = _text([s["source"] for s in samples])
        sa["n_averaged"] = np.array([s["n_averaged"] for s in samples], dtype=np.int64)
        sa["applied_kpa"] = _kpa([s.get("applied_kpa") for s in samples], channels)
        sa["measured_kpa"] = _kpa([s.get("measured_kpa") for s in samples], channels)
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
        for group in (sp, sa, ev):
            _describe(group, channels)
        _entry(f, run, report, samples, channels)
    return buffer.getvalue()
