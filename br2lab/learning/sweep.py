"""Sweeps: presets × variants × model files × seeds, each trial trained and evaluated as a Ray
task (``br2lab.learning.runner``), then summarised per configuration across its seeds.

A seed is one draw of a training run: an honest figure for a preset is the mean over many
seeds with an interval, not the best seed's. Each trial is exactly ``br2lab train`` (same config,
same seed, same weights bit for bit) followed by its evaluation, and writes the same policy
directory (``weights.pt``, ``card.json`` with the figures) plus the runner's ``result.json``.

A sweep file (TOML) gives the general case; ``br2lab sweep --preset P --seeds 0-9`` the common
one, through the same validation::

    presets = ["paper", "improved"]      # names of br2lab.learning.dqn.PRESETS
    seeds = "0-9"                        # or a list: [0, 1, 5]
    models = ["nominal", "arm2.json"]    # model names or files (default: nominal)
    episodes = 5000                      # optional: every preset's episode count
    loads = [0, 6, 9, 12, 18]            # evaluation loads in grams (default: these)
    trajectories = 10000                 # per load (default 10 000)

    [variants.lr1e-3]                    # optional: DQNConfig fields over each preset
    learning_rate = 1e-3                 # (without variants: one variant, "base")

A configuration is one (preset, variant, model); its name is the preset, then ``+variant``
unless it is ``base`` and ``@model`` unless it is ``nominal``; a trial is a configuration and a
seed, ``<configuration>-s<seed>``, and that is its directory under the sweep's.
"""

from __future__ import annotations

import dataclasses
import json
import re
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from br2lab.errors import FieldError
from br2lab.learning.cli import LOADS_G, PRESET_NAMES, run_evaluation
from br2lab.learning.seeding import SEED_MAX
from br2lab.tomlfile import TomlFileError, load_toml

MAX_SWEEP_FILE_BYTES = 64 * 1024
"""A sweep file is a few lines (a thousand seeds in a list are 6 KB): refused past this before
it is parsed."""
MAX_SEEDS = 1000
MAX_TRIALS = 10_000
MAX_TRAJECTORIES = 1_000_000
LOAD_MAX_G = 50.0
"""The rod model's largest tip load (``br2lab.physics.model.LOAD_MAX_G``)."""
BASE_VARIANT = "base"
NOMINAL_MODEL = "nominal"
SWEEP_KEYS = ("presets", "seeds", "models", "episodes", "loads", "trajectories", "variants")
FIXED_FIELDS = ("preset", "seed")
"""DQNConfig fields a variant cannot set: the sweep's presets and seeds set them."""
RESULT_KEYS = ("n", "success_rate", "success_ci95", "reached_1cm_rate", "ge_3cm",
               "mean_steps", "mean_optimal_steps", "steps_ratio")
"""Table I figures a trial keeps per load (the card keeps them all)."""
METRICS = ("success_rate", "steps_ratio", "reached_1cm_rate")
"""Per-load figures summarised across seeds."""


class SweepError(ValueError):
    """A sweep refused before anything runs; the message names the key and the limit."""


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: what ``parse_sweep`` returns and ``trials`` expands."""

    presets: tuple[str, ...]
    seeds: tuple[int, ...]
    models: tuple[str, ...] = (NOMINAL_MODEL,)
    variants: dict[str, dict] = field(default_factory=lambda: {BASE_VARIANT: {}})
    episodes: int | None = None
    loads: tuple[float, ...] = tuple(LOADS_G)
    trajectories: int = 10_000

    def to_dict(self) -> dict:
        data = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in data.items()}


# -- validation ----------------------------------------------------------------------------------


def parse_seeds(value: Any, key: str = "seeds") -> tuple[int, ...]:
    """``"0-9"``, ``"0,3,5-7"`` or a list of integers: the seeds, in order, each once. A range
    is counted before it is listed, so a text of many ranges is refused at the range that
    takes the count past ``MAX_SEEDS``, not after listing millions of seeds."""
    if isinstance(value, str):
        ranges, count = [], 0
        for part in (p.strip() for p in value.split(",")):
            start, sep, end = part.partition("-")
            try:
                first, last = int(start), int(end if sep else start)
            except ValueError:
                raise SweepError(f"{key}: {part!r} is not a seed or a range like 0-9") from None
            if last < first:
                raise SweepError(f"{key}: {part!r} is an empty range (start > end)")
            count += last - first + 1
            if count > MAX_SEEDS:
                raise SweepError(f"{key}: the ranges up to {part!r} hold {count} seeds; at most "
                                 f"{MAX_SEEDS}")
            ranges.append((first, last))
        seeds = [seed for first, last in ranges for seed in range(first, last + 1)]
    elif isinstance(value, list) and value:
        seeds = value
    else:
        raise SweepError(f"{key}: expected a range like \"0-9\" or a non-empty list of "
                         f"integers, got {value!r}")
    if len(seeds) > MAX_SEEDS:
        raise SweepError(f"{key}: {len(seeds)} seeds; at most {MAX_SEEDS}")
    for seed in seeds:
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
            raise SweepError(f"{key}: seed {seed!r} must be an integer in [0, {SEED_MAX}]")
    if len(set(seeds)) != len(seeds):
        raise SweepError(f"{key}: a seed is given twice")
    return tuple(seeds)


def parse_sweep(data: dict, source: str = "sweep", names: dict[str, str] | None = None) -> Sweep:
    """Validate a decoded sweep (a TOML file's table, or the command line's flags).

    ``names`` maps a key to the name the user wrote it under (``--seeds`` on the command line),
    so every error names what the user typed.
    """
    from br2lab.learning.dqn import PRESETS
    from br2lab.physics.modelfile import ModelFileError, load_model

    def bad(key: str, message: str) -> SweepError:
        return SweepError(f"{source}: {(names or {}).get(key, key)}: {message}")

    unknown = sorted(set(data) - set(SWEEP_KEYS))
    if unknown:
        raise SweepError(f"{source}: unknown key(s) {', '.join(unknown)}; known: "
                         f"{', '.join(SWEEP_KEYS)}")
    if "presets" not in data:
        raise bad("presets", f"required: a list of preset names ({', '.join(PRESET_NAMES)})")
    presets = data["presets"]
    if not isinstance(presets, list) or not presets:
        raise bad("presets", f"expected a non-empty list of names, got {presets!r}")
    for name in presets:
        if name not in PRESETS:
            raise bad("presets", f"unknown preset {name!r}; known: {', '.join(PRESET_NAMES)}")
    if len(set(presets)) != len(presets):
        raise bad("presets", "a preset is given twice")
    if "seeds" not in data:
        raise bad("seeds", "required: a range like \"0-9\" or a list of integers")
    try:
        seeds = parse_seeds(data["seeds"], (names or {}).get("seeds", "seeds"))
    except SweepError as error:
        raise SweepError(f"{source}: {error}") from None
    models = data.get("models", [NOMINAL_MODEL])
    if not isinstance(models, list) or not models or not all(isinstance(m, str) for m in models):
        raise bad("models", f"expected a non-empty list of model names or files, got {models!r}")
    model_names = []
    for model in models:
        try:
            model_names.append(load_model(model).name)
        except ModelFileError as error:
            raise bad("models", str(error)) from None
    if len(set(model_names)) != len(model_names):
        raise bad("models", f"two model files have the same name ({', '.join(model_names)})")
    episodes = data.get("episodes")
    if episodes is not None:              # the config's own range (DQNConfig.BOUNDS)
        try:
            PRESETS[presets[0]].replace(episodes=episodes)
        except FieldError as error:
            raise bad("episodes", error.message) from None
    loads = data.get("loads", list(LOADS_G))
    if (not isinstance(loads, list) or not loads
            or not all(_is_number_in(v, 0.0, LOAD_MAX_G) for v in loads)):
        raise bad("loads", f"{loads!r} must be a non-empty list of loads in [0, {LOAD_MAX_G:g}] g")
    if len(set(loads)) != len(loads):
        raise bad("loads", "a load is given twice")
    trajectories = data.get("trajectories", 10_000)
    if not _is_int_in(trajectories, 1, MAX_TRAJECTORIES):
        raise bad("trajectories", f"{trajectories!r} must be an integer in "
                                  f"[1, {MAX_TRAJECTORIES}]")
    variants = data.get("variants", {BASE_VARIANT: {}})
    if not isinstance(variants, dict) or not variants:
        raise bad("variants", "expected tables of DQNConfig fields, e.g. [variants.lr1e-3]")
    for name, overrides in variants.items():
        _check_variant(name, overrides, presets, bad)
    sweep = Sweep(presets=tuple(presets), seeds=seeds, models=tuple(models),
                  variants={k: dict(v) for k, v in variants.items()}, episodes=episodes,
                  loads=tuple(float(v) for v in loads), trajectories=trajectories)
    count = len(presets) * len(variants) * len(models) * len(seeds)
    if count > MAX_TRIALS:
        raise SweepError(f"{source}: {count} trials (presets × variants × models × seeds); "
                         f"at most {MAX_TRIALS}")
    return sweep


def load_sweep_file(path: str | Path) -> Sweep:
    """Read (at most ``MAX_SWEEP_FILE_BYTES``) and validate a sweep file (TOML)."""
    try:
        data = load_toml(path, MAX_SWEEP_FILE_BYTES)
    except TomlFileError as error:
        raise SweepError(f"sweep file {error}") from None
    return parse_sweep(data, source=f"sweep file {path}")


VARIANT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,31}$")
"""A variant's name is part of its trials' directory names."""

def _check_variant(name, overrides, presets, bad) -> None:
    """A variant's name, and its fields over every preset: the types and ranges are
    ``DQNConfig``'s own (``br2lab.learning.dqn.BOUNDS``), named as the file spells them."""
    from br2lab.learning.dqn import PRESETS, DQNConfig

    key = f"variants.{name}"
    if not VARIANT_NAME.match(name):
        raise bad(key, "a variant's name is 1-32 letters, digits, '.', '_' or '-'")
    if not isinstance(overrides, dict):
        raise bad(key, f"expected a table of DQNConfig fields, got {overrides!r}")
    fields = {f.name for f in dataclasses.fields(DQNConfig)}
    for field_name in overrides:
        where = f"{key}.{field_name}"
        if field_name in FIXED_FIELDS:
            raise bad(where, "is set by the sweep's presets and seeds, not by a variant")
        if field_name not in fields:
            raise bad(where, f"unknown DQNConfig field; known: "
                             f"{', '.join(n for n in fields if n not in FIXED_FIELDS)}")
    for preset in presets:
        try:
            variant_config(PRESETS[preset], overrides)
        except FieldError as error:
            raise bad(f"{key}.{error.field}", error.message) from None
        except (TypeError, ValueError) as error:
            raise bad(key, f"with preset {preset!r}: {error}") from None


def variant_config(config, overrides: dict):
    """``config`` with a variant's overrides (lists read from TOML become tuples)."""
    changes = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    return config.replace(**changes)


def _is_int_in(value, low, high) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and low <= value <= high


def _is_number_in(value, low, high) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and low <= value <= high)
# -- trials ----------------------------------------------------------------------------------------


def configuration_name(preset: str, variant: str, model: str) -> str:
    return (preset + ("" if variant == BASE_VARIANT else f"+{variant}")
            + ("" if model == NOMINAL_MODEL else f"@{model}"))


def trials(sweep: Sweep) -> list[dict]:
    """One task config per (preset, variant, model, seed): JSON, complete (the DQNConfig and
    the model file themselves, not their names), so a trial runs on any node and a resumed
    sweep can tell a finished trial of the same config from one of another."""
    from br2lab.learning.dqn import PRESETS
    from br2lab.physics.modelfile import load_model

    model_files = [load_model(m) for m in sweep.models]
    out = []
    for preset in sweep.presets:
        for variant, overrides in sweep.variants.items():
            for model_file in model_files:
                configuration = configuration_name(preset, variant, model_file.name)
                for seed in sweep.seeds:
                    config = variant_config(PRESETS[preset], overrides).replace(seed=seed)
                    if sweep.episodes is not None:
                        config = config.replace(episodes=sweep.episodes)
                    out.append({"trial": f"{configuration}-s{seed}",
                                "configuration": configuration, "preset": preset,
                                "variant": variant, "overrides": overrides, "seed": seed,
                                "model": model_file.to_dict(), "dqn": config.to_dict(),
                                "loads": list(sweep.loads),
                                "trajectories": sweep.trajectories})
    return out


def train_trial(trial: dict) -> dict:
    """The Ray task: train as ``br2lab train`` does, evaluate, return the figures and the
    policy directory's files (written by the driver into ``<sweep dir>/<trial>/``)."""
    from br2lab.control.policy import CARD_FILE, load_policy, read_card
    from br2lab.learning.artifact import save_policy, write_card
    from br2lab.learning.dqn import DQNConfig, train
    from br2lab.learning.family import training_pool
    from br2lab.physics.modelfile import from_dict
    from br2lab.physics.workspace import load_workspaces

    config = DQNConfig.from_dict(trial["dqn"])
    model = from_dict(trial["model"], source=f"trial {trial['trial']}").model
    loads = [float(v) for v in trial["loads"]]
    workspaces = load_workspaces(model, sorted(set(loads) | {0.0}))
    pool = training_pool(config, model)
    result = train(config, pool)  # seeds everything, torch threads included
    with tempfile.TemporaryDirectory() as tmp:
        # a trial's name has '+variant' and '@model', which a policy's name may not have
        directory = Path(tmp) / re.sub(r"[^A-Za-z0-9_.-]", "_", trial["trial"])
        save_policy(directory, result, pool, model)
        policy = load_policy(directory.name, model=model, directory=directory.parent)
        evaluation = run_evaluation(policy, model, {load: workspaces[load] for load in loads},
                                    trial["trajectories"], 0)
        _, card = read_card(directory.name, directory.parent)
        card["evaluation"] = evaluation
        write_card(directory, card)
        files = {path.name: path.read_bytes() for path in directory.iterdir()
                 if path.name in (CARD_FILE, "weights.pt")}
    return {"trial": trial["trial"], "configuration": trial["configuration"],
            "preset": trial["preset"], "variant": trial["variant"],
            "model": trial["model"]["name"], "seed": trial["seed"],
            "weights_sha256": card["weights_sha256"], "train_seconds": round(result.seconds, 1),
            "train_cpu_seconds": round(result.cpu_seconds, 1), "episodes": result.episodes,
            "env_steps": result.env_steps, "updates": result.updates,
            "loads": {k: {m: row[m] for m in RESULT_KEYS}
                      for k, row in evaluation["table_I"].items()},
            "files": files}


# -- summary ---------------------------------------------------------------------------------------


def interval(values) -> dict:
    """Mean with a 95 % percentile-bootstrap interval across seeds, and the interquartile mean
    (rliable's point estimate): the seed, not the evaluation's pairs, is the unit here."""
    import numpy as np
    from scipy import stats

    x = np.asarray(values, dtype=float)
    out = {"n": int(x.size), "mean": float(x.mean()), "ci95": None,
           "iqm": float(stats.trim_mean(x, 0.25)), "median": float(np.median(x)),
           "min": float(x.min()), "max": float(x.max())}
    if x.size >= 2:
        if np.ptp(x) == 0:
            out["ci95"] = [float(x[0]), float(x[0])]
        else:
            boot = stats.bootstrap((x,), np.mean, confidence_level=0.95, n_resamples=10_000,
                                   method="percentile", rng=np.random.default_rng(0))
            out["ci95"] = [float(boot.confidence_interval.low),
                           float(boot.confidence_interval.high)]
    return out


def summarise(results: list[dict]) -> dict:
    """Per configuration: its seeds, and ``interval`` of each figure per load and of the
    training time."""
    groups: dict[str, list[dict]] = {}
    for row in results:
        groups.setdefault(row["configuration"], []).append(row)
    summary = {}
    for name, rows in groups.items():
        loads = rows[0]["loads"].keys()
        summary[name] = {
            "preset": rows[0]["preset"], "variant": rows[0]["variant"],
            "model": rows[0]["model"], "seeds": [r["seed"] for r in rows],
            "train_seconds": interval([r["train_seconds"] for r in rows]),
            "train_cpu_seconds": interval([r["train_cpu_seconds"] for r in rows]),
            "loads": {k: {m: interval([r["loads"][k][m] for r in rows]) for m in METRICS}
                      for k in loads}}
    return summary


def format_summary(summary: dict) -> str:
    """The table printed at the end of a sweep: one row per configuration and load."""
    def with_ci(s, scale, digits):
        low, high = s["ci95"] or (s["mean"], s["mean"])
        return (f"{scale * s['mean']:.{digits}f} [{scale * low:.{digits}f}, "
                f"{scale * high:.{digits}f}]")

    rows = ["success = plan error <= 1.5 cm, in %; ratio = transitions / fair optimum; mean "
            "[95 % bootstrap interval over seeds], IQM, min-max",
            f"{'configuration':<22} {'seeds':>5} {'load':>5}  {'success':<22} {'IQM':>6} "
            f"{'min-max':>13}  {'ratio':<21} {'train s':>7}"]
    for name, entry in summary.items():
        for i, (load, figures) in enumerate(entry["loads"].items()):
            s = figures["success_rate"]
            first = i == 0
            rows.append(
                f"{name if first else '':<22} {len(entry['seeds']) if first else '':>5} "
                f"{load + ' g':>5}  {with_ci(s, 100, 2):<22} {100 * s['iqm']:6.2f} "
                f"{100 * s['min']:6.2f}-{100 * s['max']:6.2f}  "
                f"{with_ci(figures['steps_ratio'], 1, 3):<21} "
                f"{format(entry['train_seconds']['mean'], '7.0f') if first else '':>7}")
    return "\n".join(rows)


def plot_spread(results: list[dict], summary: dict, path: str | Path) -> Path:
    """Per configuration and load, one dot per seed with the mean and its interval: the
    success rate (left) and the steps against the optimum (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    names = list(summary)
    loads = list(next(iter(summary.values()))["loads"])
    width = 0.8 / len(names)
    for c, name in enumerate(names):
        rows = [r for r in results if r["configuration"] == name]
        for ax, metric, scale in ((axes[0], "success_rate", 100.0), (axes[1], "steps_ratio", 1.0)):
            for i, load in enumerate(loads):
                x = i - 0.4 + width * (c + 0.5)
                values = np.array([r["loads"][load][metric] for r in rows]) * scale
                jitter = np.linspace(-width / 4, width / 4, len(values))
                ax.scatter(x + jitter, values, s=14, color=f"C{c}", alpha=0.7,
                           label=name if i == 0 else None)
                s = summary[name]["loads"][load][metric]
                low, high = (s["ci95"] or [s["mean"], s["mean"]])
                ax.errorbar(x, s["mean"] * scale, yerr=[[(s["mean"] - low) * scale],
                                                        [(high - s["mean"]) * scale]],
                            fmt="_", color="black", markersize=14, capsize=3)
    for ax, label in ((axes[0], "success within 1.5 cm (%)"),
                      (axes[1], "transitions / fair optimum")):
        ax.set_xticks(range(len(loads)), [f"{load} g" for load in loads])
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Per-seed spread (dots), mean and 95 % bootstrap interval (black)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# -- running ---------------------------------------------------------------------------------------


def run_sweep(sweep: Sweep, json_path: str | Path, directory: str | Path,
              address: str | None = None, progress: bool = True) -> dict:
    """Every trial on Ray (resuming: finished trials in ``directory`` are not redone), then
    the summary: written to ``json_path``, with the spread figure beside the trials."""
    from br2lab.learning.runner import run_tasks

    tasks = trials(sweep)
    threads = max(t["dqn"]["threads"] for t in tasks)
    start = time.perf_counter()
    results = run_tasks(train_trial, tasks, address=address, store=directory,
                        key=lambda t: t["trial"], num_cpus=threads, progress=progress,
                        desc="sweep")
    summary = summarise(results)
    directory = Path(directory)
    figure = plot_spread(results, summary, directory / "spread.png")
    out = {"sweep": sweep.to_dict(), "directory": str(directory), "figure": str(figure),
           "seconds": round(time.perf_counter() - start, 1), "trials": results,
           "summary": summary}
    json_path = Path(json_path)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(out, indent=2) + "\n")
    return out
