"""A run measured against its plan, in the shape of the paper's Table II.

Per waypoint: the target, the planned pressures, the predicted tip and error, the measured tip
(the digitizer samples stored against the waypoint's last step, averaged) and its error, and
whether the waypoint was reachable (else the distance to the nearest reachable point, as Table
III). Below: mean and standard deviation of the errors over the reachable waypoints that were
measured, the paper's summary statistic.

Units, as everywhere in br2lab's JSON (``docs/formats.md``): SI, the unit the key's suffix
(``_m``, ``_kpa``, ``_g``). The report's tables are read in centimetres, as the paper's, so each
length is also given in cm under the same name with ``_cm`` (``predicted_error_cm`` beside
``predicted_error_m``): the aliases the CSV, the Markdown, the web UI and scripts written
before 0.3.0 read. Both are rounded to 10 µm.

A feedback run's waypoints also carry the open-loop error (measured at the plan's last step for
the waypoint), the error after each correction, and the corrections used; its measured tip is
the final one. A calibration or load-estimation run has no waypoints but its measured points
(``points``); the service adds what was fitted from them.

Pressures are the run's arm's, per channel: each row's ``pressures_kpa`` {channel: kPa} in
the arm's order, and beside it the generated ``<channel>_kpa`` aliases (the BR²'s ``bend_kpa``,
``rot1_kpa``, ``rot2_kpa`` that scripts read); the report's ``channels`` names them in order,
from the plan (a plan stored before plans carried ``pressures_kpa`` gives its aliases).

Rendered as JSON (the data), CSV (one row per waypoint) or Markdown (for a lab notebook).
"""

from __future__ import annotations

import csv
import io
import math
from typing import Any

import numpy as np

from br2lab.physics.arm import ALIAS_SUFFIX, alias_pressures, pressure_aliases

FORMATS = ("json", "csv", "md")


def build_report(run: dict[str, Any], setpoints: list[dict[str, Any]],
                 samples: list[dict[str, Any]]) -> dict[str, Any]:
    """The report of a run (``RunStore.get_run``) from its stored setpoints and samples."""
    plan = run["plan"]
    by_step: dict[int, list[np.ndarray]] = {}
    for s in samples:
        by_step.setdefault(int(s["step"]), []).append(np.array([s["x_m"], s["y_m"], s["z_m"]]))
    channels = run_channels(plan, setpoints)
    kind = run.get("kind", "open_loop")
    if kind in ("calibration", "load_estimate"):
        return _in_metres(_points_report(run, setpoints, by_step, channels))
    # the run's steps of each waypoint's last plan step, and of its corrections, in order
    run_step_of = {sp["plan_step"]: sp["step"] for sp in setpoints
                   if sp.get("plan_step") is not None}
    corrections: dict[int, list[int]] = {}
    for sp in setpoints:
        if sp.get("kind") == "correction":
            corrections.setdefault(int(sp["waypoint"]), []).append(int(sp["step"]))
    rows = []
    for w in plan["waypoints"]:
        target = np.asarray(w["target_m"])
        last = w["first_step"] + w["n_steps"] - 1
        open_loop = by_step.get(run_step_of.get(last, last))
        corrected = [by_step[s] for s in corrections.get(w["index"], []) if s in by_step]
        measured = corrected[-1] if corrected else open_loop
        tip = np.mean(measured, axis=0) if measured else None
        errors = [round(100.0 * float(np.linalg.norm(np.mean(m, axis=0) - target)), 3)
                  for m in ([open_loop] if open_loop else []) + corrected]
        rows.append({
            "waypoint": w["index"],
            "number": w["index"] + 1,
            "target_cm": _cm(target),
            "half": w["half"],
            **_kpa_keys(pressures_of(w), channels), "steps": w["n_steps"],
            "on_target": bool(w.get("on_target", True)),
            "predicted_tip_cm": _cm(w["predicted_tip_m"]),
            "predicted_error_cm": round(100.0 * w["predicted_error_m"], 3),
            "measured_tip_cm": None if tip is None else _cm(tip),
            "measured_error_cm": None if tip is None else
            round(100.0 * float(np.linalg.norm(tip - target)), 3),
            "measured_vs_predicted_cm": None if tip is None else
            round(100.0 * float(np.linalg.norm(tip - np.asarray(w["predicted_tip_m"]))), 3),
            "n_samples": 0 if measured is None else len(measured),
            "reachable": bool(w["reachable"]),
            "nearest_distance_cm": round(100.0 * w["nearest_distance_m"], 3),
            "open_loop_error_cm": errors[0] if errors else None,
            "errors_cm": errors,
            "corrections": len(corrected),
        })
    reachable = [r for r in rows if r["reachable"]]
    return _in_metres({
        **_meta(run), "policy": plan.get("policy", ""), "method": plan.get("method", ""),
        "policy_hash": plan.get("policy_hash", ""), "model_hash": plan.get("model_hash", ""),
        "tolerance_m": plan.get("tolerance_m"), "channels": list(channels), "waypoints": rows,
        "summary": {
            "n_waypoints": len(rows), "n_reachable": len(reachable),
            "n_measured": sum(r["measured_error_cm"] is not None for r in reachable),
            **_stats("predicted_error", [r["predicted_error_cm"] for r in reachable]),
            **_stats("measured_error", [r["measured_error_cm"] for r in reachable
                                        if r["measured_error_cm"] is not None]),
            **_stats("open_loop_error", [r["open_loop_error_cm"] for r in reachable
                                         if r["open_loop_error_cm"] is not None]),
            "corrections": sum(r["corrections"] for r in rows),
        },
    })


def pressures_of(row: dict[str, Any]) -> dict[str, float]:
    """A waypoint's, step's or setpoint's pressures {channel: kPa}: its ``pressures_kpa``, or
    (stored before plans carried them) its ``<channel>_kpa`` aliases."""
    pressures = row.get("pressures_kpa")
    return dict(pressures) if isinstance(pressures, dict) else alias_pressures(row)


def run_channels(plan: dict[str, Any], setpoints: list[dict[str, Any]]) -> tuple[str, ...]:
    """The run's channels in its arm's order: those of its plan's steps and waypoints, then
    any only its setpoints name (a calibration's plan has no steps)."""
    names: dict[str, None] = {}
    for row in [*plan.get("steps", ()), *plan.get("waypoints", ()), *setpoints]:
        names.update(dict.fromkeys(pressures_of(row)))
    return tuple(names)


def _kpa_keys(pressures: dict[str, float], channels) -> dict[str, Any]:
    """A row's pressures to 0.01 kPa as ``pressures_kpa`` and its ``<channel>_kpa`` aliases,
    every channel of the run (one the row lacks is vented: 0)."""
    kpa = {c: round(float(pressures.get(c, 0.0)), 2) for c in channels}
    return {"pressures_kpa": kpa, **pressure_aliases(kpa)}


def _in_metres(report: dict[str, Any]) -> dict[str, Any]:
    """The report with every ``<name>_cm`` length also as ``<name>_m`` (the JSON's unit)."""
    def metres(v):
        if v is None:
            return None
        return [metres(x) for x in v] if isinstance(v, list) else round(v / 100.0, 5)

    def walk(v):
        if isinstance(v, list):
            return [walk(x) for x in v]
        if not isinstance(v, dict):
            return v
        out = {}
        for k, x in v.items():
            out[k] = walk(x)
            if k.endswith("_cm") and f"{k[:-3]}_m" not in v:
                out[f"{k[:-3]}_m"] = metres(x)
        return out

    return walk(report)


def _points_report(run: dict[str, Any], setpoints: list[dict[str, Any]],
                   by_step: dict[int, list[np.ndarray]], channels) -> dict[str, Any]:
    """A calibration or load-estimation run: its measured setpoints and what was measured."""
    points = []
    for sp in setpoints:
        measured = by_step.get(int(sp["step"]))
        if not measured or sp.get("kind") == "approach":
            continue
        points.append({"step": sp["step"], "kind": sp.get("kind", ""),
                       **_kpa_keys(pressures_of(sp), channels),
                       "measured_tip_cm": _cm(np.mean(measured, axis=0))})
    return {**_meta(run), "model_hash": run["plan"].get("model_hash", ""),
            "channels": list(channels), "waypoints": [], "points": points,
            "summary": {"n_points": len(points)}}


def _meta(run: dict[str, Any]) -> dict[str, Any]:
    """What a published table needs to say where it came from."""
    meta = run.get("meta", {})
    return {"run_id": run["id"], "kind": run.get("kind", "open_loop"),
            "controller": run.get("controller", {}), "label": run.get("label", ""),
            "state": run["state"], "reason": run.get("reason", ""), "load_g": run["load_g"],
            "true_load_g": meta.get("true_load_g"), "rig": meta.get("rig", ""),
            "settle_s": run.get("settle_s"), "created_at": run.get("created_at"),
            "warnings": list(meta.get("warnings", [])),
            "resumed": list(meta.get("resumed", []))}


def _cm(v) -> list[float]:
    return [round(100.0 * float(x), 3) for x in v]


def _stats(name: str, values: list[float]) -> dict[str, float | None]:
    """Mean and sample standard deviation (ddof = 1, as a lab reports scatter); the mean is
    None if empty, the sd if fewer than two (one value has no scatter to report)."""
    if not values:
        return {f"{name}_mean_cm": None, f"{name}_std_cm": None}
    a = np.asarray(values, dtype=float)
    std = round(float(a.std(ddof=1)), 3) if a.size > 1 else None
    return {f"{name}_mean_cm": round(float(a.mean()), 3), f"{name}_std_cm": std}


def csv_columns(channels) -> tuple[str, ...]:
    """One row per waypoint (numbered from 1), a ``<channel>_kpa`` column per channel of the
    run (the BR²'s ``bend_kpa, rot1_kpa, rot2_kpa``); kPa to 0.01, cm to 0.01 (0.1 mm)."""
    return ("waypoint", "target_x_cm", "target_y_cm", "target_z_cm", "half",
            *(f"{c}{ALIAS_SUFFIX}" for c in channels), "steps", "predicted_error_cm",
            "measured_x_cm", "measured_y_cm", "measured_z_cm", "measured_error_cm",
            "measured_vs_predicted_cm", "open_loop_error_cm", "corrections", "n_samples",
            "on_target", "reachable", "nearest_distance_cm")

META_KEYS = ("run_id", "label", "kind", "state", "reason", "load_g", "true_load_g", "method",
             "policy", "policy_hash", "model_hash", "rig", "settle_s", "tolerance_m")


def _cell(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return f"{v:.2f}"
    text = " ".join(str(v).splitlines())        # one line: the metadata block is line based
    # an operator's text that a spreadsheet would run as a formula is kept as text
    return "'" + text if text[:1] in ("=", "+", "-", "@", "\t") and isinstance(v, str) else text


def _md(text: str) -> str:
    """An operator's text (label, reason) inside a Markdown table or heading, as it was typed."""
    return " ".join(str(text).splitlines()).replace("|", "\\|")


def render_csv(report: dict[str, Any]) -> str:
    """A metadata block (``# key: value`` lines), then one row per waypoint: a file that says
    which run, load, policy, model, rig and settle time its numbers come from."""
    out = io.StringIO()
    for key in META_KEYS:
        if key in report:
            out.write(f"# {key}: {_cell(report[key])}\n")
    for warning in report.get("warnings", []):
        out.write(f"# warning: {warning}\n")
    writer = csv.writer(out, lineterminator="\n")
    channels = report["channels"]
    writer.writerow(csv_columns(channels))
    for r in report["waypoints"]:
        measured = r["measured_tip_cm"] or [None] * 3
        writer.writerow([_cell(v) for v in (
            r["number"], *r["target_cm"], r["half"], *(r["pressures_kpa"][c] for c in channels),
            r["steps"], r["predicted_error_cm"], *measured, r["measured_error_cm"],
            r["measured_vs_predicted_cm"], r["open_loop_error_cm"], r["corrections"],
            r["n_samples"], r["on_target"], r["reachable"], r["nearest_distance_cm"])])
    return out.getvalue()


def _fmt(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:.{digits}f}"


def _kpa_head(channels) -> str:
    return f"{' / '.join(channels)} (kPa)"


def _kpa_cell(pressures: dict[str, float], channels) -> str:
    return " / ".join(f"{pressures[c]:.2f}" for c in channels)


def _mean_sd(mean, sd) -> str:
    return f"{_fmt(mean)} ± {_fmt(sd)}" if sd is not None else _fmt(mean)


def render_markdown(report: dict[str, Any]) -> str:
    if not report["waypoints"]:
        return _points_markdown(report)
    s = report["summary"]
    feedback = report.get("kind") == "feedback"
    channels = report["channels"]
    lines = [
        f"### Run {report['run_id']}{' — ' + _md(report['label']) if report['label'] else ''}: "
        f"{report['state']}, load {report['load_g']:g} g"
        + (f" (the simulated arm carried {report['true_load_g']:g} g)"
           if report.get("true_load_g") not in (None, report["load_g"]) else "")
        + f", {report['method']}{' (' + report['policy'] + ')' if report['policy'] else ''}"
        + (", closed loop" if feedback else ""),
        "",
        f"| waypoint | target (cm) | {_kpa_head(channels)} | steps | predicted error (cm) "
        + ("| open-loop error (cm) | corrections " if feedback else "")
        + "| measured error (cm) | reachable |",
        "|---:|---|---|---:|---:|" + ("---:|---:|" if feedback else "") + "---:|---|",
    ]
    for r in report["waypoints"]:
        target = ", ".join(f"{v:.2f}" for v in r["target_cm"])
        reach = "yes" if r["reachable"] else f"no ({r['nearest_distance_cm']:.2f} cm away)"
        predicted = _fmt(r["predicted_error_cm"]) + ("" if r["on_target"] else " (miss)")
        extra = (f"| {_fmt(r['open_loop_error_cm'])} | {r['corrections']} " if feedback else "")
        lines.append(f"| {r['number']} | ({target}) | {_kpa_cell(r['pressures_kpa'], channels)}"
                     f" | {r['steps']} | {predicted} {extra}"
                     f"| {_fmt(r['measured_error_cm'])} | {reach} |")
    lines += [
        "",
        f"Reachable waypoints: {s['n_reachable']} of {s['n_waypoints']} "
        f"({s['n_measured']} measured). Predicted error "
        f"{_mean_sd(s['predicted_error_mean_cm'], s['predicted_error_std_cm'])} cm; measured "
        f"error {_mean_sd(s['measured_error_mean_cm'], s['measured_error_std_cm'])} cm "
        "(mean ± sample standard deviation, where there are two or more).",
        "",
        f"Model {report.get('model_hash', '')}"
        + (f", policy {report['policy']} {report.get('policy_hash', '')[:12]}"
           if report.get("policy") else "")
        + f", rig {report.get('rig', '')}, settle {_fmt(report.get('settle_s'))} s.",
    ]
    if report.get("reason"):
        lines += ["", f"Reason: {_md(report['reason'])}"]
    lines += [f"\nResumed after an interruption at waypoint {r['waypoint'] + 1} (its first "
              f"plan step {r['plan_step']}, run step {r['step']}), {r['kept_samples']} samples "
              "kept." for r in report.get("resumed", [])]
    lines += [f"\nWarning: {w}" for w in report.get("warnings", [])]
    return "\n".join(lines) + "\n"


def _points_markdown(report: dict[str, Any]) -> str:
    """A calibration's or a load estimate's points, with the fits or the estimate."""
    lines = [f"### Run {report['run_id']} ({report['kind']})"
             f"{' — ' + _md(report['label']) if report['label'] else ''}: {report['state']}, "
             f"load {report['load_g']:g} g", ""]
    if "load_estimate_g" in report:
        lines += [f"Load estimate: {report['load_estimate_g']:.2f} ± "
                  f"{report['load_estimate_sd_g']:.2f} g (model {report.get('model', '')}; "
                  f"rms of what remains {1000 * report['rms_m']:.2f} mm).", ""]
    for fit in report.get("fits", []):
        held = fit.get("kfold_rms_m")
        lines += [f"Fit {fit['model']}: rms {1000 * fit['rms_before_m']:.2f} mm before, "
                  f"{1000 * fit['rms_m']:.2f} mm after, held out "
                  + (f"{1000 * held:.2f} mm" if held is not None else "–")
                  + f" ({fit['n_points']} points).", ""]
    channels = report["channels"]
    lines += [f"| step | {_kpa_head(channels)} | measured tip (cm) |", "|---:|---|---|"]
    for p in report["points"]:
        tip = ", ".join(f"{v:.2f}" for v in p["measured_tip_cm"])
        lines.append(f"| {p['step']} | {_kpa_cell(p['pressures_kpa'], channels)} | ({tip}) |")
    return "\n".join(lines) + "\n"


# -- several runs side by side (the paper's Table II sets its loads beside one another) ------

def compare_reports(reports: list[dict[str, Any]]) -> dict[str, Any]:
    """Reports of several runs (e.g. one per load) as one table: per waypoint number, each
    run's pressures and errors; per run, its summary. ``channels``: every run's, in order of
    first appearance (runs of one arm share them)."""
    channels = list(dict.fromkeys(c for rep in reports for c in rep.get("channels", ())))
    numbers = sorted({r["number"] for rep in reports for r in rep["waypoints"]})
    rows = []
    for n in numbers:
        cells = []
        for rep in reports:
            row = next((r for r in rep["waypoints"] if r["number"] == n), None)
            cells.append(None if row is None else {
                **_kpa_keys(row["pressures_kpa"], channels), **{k: row[k] for k in (
                    "predicted_error_cm", "measured_error_cm", "reachable", "on_target",
                    "nearest_distance_cm", "corrections")}})
        rows.append({"number": n, "runs": cells})
    runs = [{k: rep.get(k) for k in ("run_id", "label", "state", "kind", "load_g",
                                     "true_load_g", "method", "policy", "model_hash")}
            | {k: rep["summary"].get(k) for k in (
                "n_reachable", "n_measured", "predicted_error_mean_cm", "predicted_error_std_cm",
                "measured_error_mean_cm", "measured_error_std_cm")} for rep in reports]
    return {"channels": channels, "runs": runs, "waypoints": rows}


def render_comparison(table: dict[str, Any], fmt: str) -> str:
    runs, rows, channels = table["runs"], table["waypoints"], table.get("channels", [])
    if fmt == "csv":
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(["waypoint", "run_id", "load_g", "label",
                         *(f"{c}{ALIAS_SUFFIX}" for c in channels), "predicted_error_cm",
                         "measured_error_cm", "reachable"])
        for row in rows:
            for run, cell in zip(runs, row["runs"]):
                if cell is not None:
                    writer.writerow([_cell(v) for v in (
                        row["number"], run["run_id"], run["load_g"], run["label"],
                        *(cell["pressures_kpa"][c] for c in channels),
                        cell["predicted_error_cm"], cell["measured_error_cm"],
                        cell["reachable"])])
        return out.getvalue()
    head = "| waypoint | " + " | ".join(
        f"run {r['run_id']}, {r['load_g']:g} g: {_kpa_head(channels)} · predicted / measured cm"
        for r in runs) + " |"
    lines = ["### Table II: " + ", ".join(
        f"run {r['run_id']}" + (f" ({_md(r['label'])})" if r["label"] else "") for r in runs),
        "", head,
             "|---:|" + "---|" * len(runs)]
    for row in rows:
        cells = []
        for cell in row["runs"]:
            if cell is None:
                cells.append("")
                continue
            mark = "" if cell["reachable"] else " *"
            cells.append(f"{_kpa_cell(cell['pressures_kpa'], channels)} · "
                         f"{_fmt(cell['predicted_error_cm'])} / "
                         f"{_fmt(cell['measured_error_cm'])}{mark}")
        lines.append(f"| {row['number']} | " + " | ".join(cells) + " |")
    lines += ["", "Mean ± sd over the reachable waypoints (* unreachable): " + "; ".join(
        f"run {r['run_id']}: predicted "
        f"{_mean_sd(r['predicted_error_mean_cm'], r['predicted_error_std_cm'])}, measured "
        f"{_mean_sd(r['measured_error_mean_cm'], r['measured_error_std_cm'])} cm" for r in runs)]
    return "\n".join(lines) + "\n"
