"""Sweep files and flags: every bad input is refused before anything runs, exit 2, with a
message naming the key and the limit; good ones expand into the trials they say."""

from __future__ import annotations

import tracemalloc

import pytest

from br2lab.cli import main
from br2lab.learning.dqn import PRESETS
from br2lab.learning.sweep import (
    MAX_SEEDS,
    MAX_SWEEP_FILE_BYTES,
    SEED_MAX,
    SweepError,
    interval,
    load_sweep_file,
    parse_seeds,
    trials,
)


def _refused(capsys, argv) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("text, expected", [
    ('presets = ["paper"]\nseeds = "0-1"\nseedz = 3', "unknown key(s) seedz"),
    ('seeds = "0-1"', "presets: required"),
    ('presets = ["papper"]\nseeds = "0-1"', "presets: unknown preset 'papper'"),
    ('presets = ["paper"]', "seeds: required"),
    ('presets = ["paper"]\nseeds = "9-0"', "seeds: '9-0' is an empty range"),
    ('presets = ["paper"]\nseeds = "0-5000"', f"at most {MAX_SEEDS}"),
    ('presets = ["paper"]\nseeds = [-1]', f"in [0, {SEED_MAX}]"),
    ('presets = ["paper"]\nseeds = [1, 1]', "seeds: a seed is given twice"),
    ('presets = ["paper"]\nseeds = "0"\nloads = [0, 60]', "loads: [0, 60] must be"),
    ('presets = ["paper"]\nseeds = "0"\nepisodes = 0', "episodes: = 0 must be an integer in [1,"),
    ('presets = ["paper"]\nseeds = "0"\ntrajectories = 2.5', "trajectories: 2.5 must be"),
    ('presets = ["paper"]\nseeds = "0"\nmodels = ["no-such-arm"]', "no-such-arm"),
    ('presets = ["paper"]\nseeds = "0"\n[variants.fast]\nlearnin_rate = 1e-3',
     "variants.fast.learnin_rate: unknown DQNConfig field"),
    ('presets = ["paper"]\nseeds = "0"\n[variants.fast]\nlearning_rate = "high"',
     "variants.fast.learning_rate: = 'high' must be a finite number"),
    ('presets = ["paper"]\nseeds = "0"\n[variants.far]\ngamma = 1.5',
     "variants.far.gamma: = 1.5 must be a finite number in [0.001, 1]"),
    ('presets = ["paper"]\nseeds = "0"\n[variants.s]\nseed = 3',
     "variants.s.seed: is set by the sweep"),
    ('presets = ["paper"]\nseeds = "0"\n[variants."a/b"]\ngamma = 0.9', "variants.a/b: a variant"),
    ('presets = ["paper"\nseeds = "0"', "not valid TOML"),
])
def test_bad_sweep_files_are_refused_naming_the_key(tmp_path, capsys, text, expected):
    path = tmp_path / "sweep.toml"
    path.write_text(text + "\n")
    err = _refused(capsys, ["sweep", str(path), "--json", str(tmp_path / "out.json")])
    assert expected in err and str(path) in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, expected", [
    (["--preset", "paper", "--seeds", "9-0"], "argument --seeds: '9-0' is an empty range"),
    (["--preset", "paper", "--seeds", "0-1000"], f"at most {MAX_SEEDS}"),
    (["--preset", "paper", "--seeds", "x"], "argument --seeds: 'x' is not a seed"),
    (["--preset", "paper"], "--seeds is required without a sweep file"),
    (["--seeds", "0-1"], "--preset is required"),
    (["--preset", "paper", "--seeds", "0", "--loads", "0,70"], "--loads: [0.0, 70.0] must be"),
    (["--preset", "paper", "--seeds", "0", "--model", "no-such-arm"], "no-such-arm"),
])
def test_bad_flags_are_refused_naming_the_flag(tmp_path, capsys, argv, expected):
    err = _refused(capsys, ["sweep", *argv, "--json", str(tmp_path / "out.json")])
    assert expected in err


def test_a_file_and_flags_together_are_refused(tmp_path, capsys):
    path = tmp_path / "sweep.toml"
    path.write_text('presets = ["paper"]\nseeds = "0-1"\n')
    err = _refused(capsys, ["sweep", str(path), "--seeds", "0-3", "--json", str(tmp_path / "o")])
    assert "or with --seeds, not both" in err


def test_a_sweep_file_expands_into_its_trials(tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text('presets = ["paper", "improved"]\nseeds = "3,5-6"\nepisodes = 40\n'
                    'loads = [0, 18]\ntrajectories = 50\n'
                    '[variants.base]\n[variants.lr1e-3]\nlearning_rate = 1e-3\n'
                    'hidden = [32, 32]\n')
    sweep = load_sweep_file(path)
    tasks = trials(sweep)
    assert len(tasks) == 2 * 2 * 1 * 3
    names = [t["trial"] for t in tasks]
    assert names[:4] == ["paper-s3", "paper-s5", "paper-s6", "paper+lr1e-3-s3"]
    assert len(set(names)) == len(names)
    task = tasks[3]
    expected = PRESETS["paper"].replace(seed=3, episodes=40, learning_rate=1e-3,
                                        hidden=(32, 32))
    assert task["dqn"] == expected.to_dict()
    assert task["loads"] == [0.0, 18.0] and task["trajectories"] == 50
    assert task["model"]["name"] == "nominal" and task["model"]["hash"]


@pytest.mark.parametrize("line, expected", [
    # each of these was accepted, and trained (or tried to allocate) what it said
    ("learning_rate = inf", "variants.v.learning_rate: = inf must be a finite number in "
                            "[1e-07, 1]"),
    ("learning_rate = nan", "variants.v.learning_rate: = nan must be a finite number"),
    ("hidden = [1e9, 1e9]", "variants.v.hidden: = (1000000000.0, 1000000000.0) must be 1 to 8 "
                            "layers of integer widths in [1, 2048]"),
    ("hidden = [1000000000, 1000000000]", "variants.v.hidden: = (1000000000, 1000000000) must "
                                          "be 1 to 8 layers"),
    ("hidden = [true, 64]", "variants.v.hidden: = (True, 64) must be 1 to 8 layers"),
    ("num_envs = 1000000000", "variants.v.num_envs: = 1000000000 must be an integer in [1, "
                              "1024]"),
    ("num_envs = 1e9", "variants.v.num_envs: = 1000000000.0 must be an integer"),
    ("buffer_size = 1000000000000000", "variants.v.buffer_size: = 1000000000000000 must be an "
                                       "integer in [batch_size (32), 2000000]"),
    ("threads = 100000", "variants.v.threads: = 100000 must be an integer in [1, 256]"),
    ("batch_size = true", "variants.v.batch_size: = True must be an integer"),
    ("double = 1", "variants.v.double: = 1 must be true or false"),
    ("learning_starts = 60000", "variants.v.learning_starts: = 60000 must be an integer in "
                                "[batch_size (32), buffer_size (50000)]"),
    ("max_episode_steps = 1000000", "variants.v.max_episode_steps: = 1000000 must be"),
    ("max_grad_norm = -inf", "variants.v.max_grad_norm: = -inf must be a finite number"),
])
def test_every_number_of_a_variant_is_bounded(tmp_path, line, expected):
    """Read, not run: were a bound broken, ``br2lab sweep`` would start training what the file
    says (the refusal's exit status 2 is the command line's for any SweepError, above)."""
    path = tmp_path / "sweep.toml"
    path.write_text(f'presets = ["paper"]\nseeds = "0"\n[variants.v]\n{line}\n')
    with pytest.raises(SweepError) as info:
        load_sweep_file(path)
    assert expected in str(info.value) and str(path) in str(info.value)


def test_a_sweep_file_nested_deeper_than_the_parser_goes_is_refused(tmp_path, capsys):
    """1 000 nested arrays (2 KB) were a RecursionError traceback out of tomllib."""
    path = tmp_path / "sweep.toml"
    path.write_text('presets = ["paper"]\nseeds = "0"\n[variants.v]\nhidden = '
                    + "[" * 1000 + "]" * 1000 + "\n")
    err = _refused(capsys, ["sweep", str(path), "--json", str(tmp_path / "out.json")])
    assert f"sweep file {path}: nested too deeply" in err and "Traceback" not in err


def test_a_sweep_file_larger_than_the_cap_is_refused_before_it_is_parsed(tmp_path):
    """The cap is on the bytes, read no further than one past it: /dev/zero is refused too
    (it was read until memory ran out)."""
    path = tmp_path / "sweep.toml"
    path.write_text('presets = ["paper"]\nseeds = "0"\n' + "# padding\n" * 7000)
    with pytest.raises(SweepError, match=f"^sweep file {path}: larger than "
                                         f"{MAX_SWEEP_FILE_BYTES} bytes"):
        load_sweep_file(path)
    with pytest.raises(SweepError, match="not a regular file"):
        load_sweep_file("/dev/zero")
    with pytest.raises(SweepError, match="not a regular file"):
        load_sweep_file(tmp_path)


def test_a_seed_count_is_refused_from_its_ranges_before_any_seed_is_listed():
    """``seeds = "0-999,1000-1999,…"`` (each range under the cap, 117 KiB of them) was
    expanded into millions of seeds before the count was checked: 42 s and 625 MiB. The
    count is the sum of the ranges' lengths, checked as each range is read."""
    text = ",".join(f"{1000 * i}-{1000 * i + 999}" for i in range(1000))   # a million seeds
    tracemalloc.start()
    try:
        with pytest.raises(SweepError, match=f"seeds: the ranges up to '1000-1999' hold 2000 "
                                             f"seeds; at most {MAX_SEEDS}"):
            parse_seeds(text)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 2_000_000, f"{peak} bytes: the seeds were listed before they were counted"
    assert len(parse_seeds(f"0-{MAX_SEEDS - 2},{MAX_SEEDS + 5}")) == MAX_SEEDS
    with pytest.raises(SweepError, match=f"at most {MAX_SEEDS}"):
        parse_seeds(f"0-{MAX_SEEDS - 1},{MAX_SEEDS + 5}")


def test_seed_ranges():
    assert parse_seeds("0-3") == (0, 1, 2, 3)
    assert parse_seeds("7,0-1") == (7, 0, 1)
    assert parse_seeds([4, 2]) == (4, 2)
    for bad in ("", "3-", "1-0", [True], "0-1,1"):
        with pytest.raises(SweepError, match="seeds"):
            parse_seeds(bad)


def test_interval_over_seeds():
    s = interval([0.97, 0.86, 0.91, 0.95])
    assert s["mean"] == pytest.approx(0.9225) and s["n"] == 4
    assert s["min"] == 0.86 and s["max"] == 0.97
    assert s["min"] <= s["ci95"][0] < s["mean"] < s["ci95"][1] <= s["max"]
    assert s["iqm"] == pytest.approx((0.91 + 0.95) / 2)
    assert interval([1.0, 1.0, 1.0])["ci95"] == [1.0, 1.0]
    assert interval([0.5])["ci95"] is None
