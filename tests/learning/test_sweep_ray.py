"""Sweeps on embedded Ray: a tiny sweep's policies are those of a plain ``br2lab train`` bit for
bit; the runner keeps order, ships files, reports failures, and a killed run resumes without
redoing finished tasks."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

if os.environ.get("BR2LAB_REQUIRE_RAY"):
    import ray  # CI installs the sweep extra: a missing Ray is a failure there, not a skip
else:
    ray = pytest.importorskip("ray", reason="the sweep extra (pip install -e '.[sweep]')")

from br2lab.cli import main  # noqa: E402
from br2lab.control.policy import load_policy  # noqa: E402
from br2lab.learning.runner import RESULT_FILE, TaskError, connect, run_tasks  # noqa: E402
from br2lab.physics.modelfile import load_model  # noqa: E402

pytestmark = pytest.mark.slow
HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def embedded_ray():
    """One embedded Ray for the module (its start-up is the slow part); run_tasks reuses it."""
    started = connect(None)
    yield
    if started:
        ray.shutdown()


def count_call(config: dict) -> dict:
    """A task that leaves one marker file per call, waits while ``hold`` exists for x == 2,
    fails for x < 0, and returns a file besides its figures."""
    calls = Path(config["calls"])
    (calls / f"{config['x']}-{time.time_ns()}").touch()
    while config["x"] == 2 and (calls / "hold").exists():
        time.sleep(0.05)
    if config["x"] < 0:
        raise ValueError(f"negative x {config['x']}")
    return {"square": config["x"] ** 2, "files": {"note.txt": f"x={config['x']}".encode()}}


def calls_of(calls: Path, x: int) -> int:
    return len(list(calls.glob(f"{x}-*")))


def test_run_tasks_orders_stores_and_skips_finished(embedded_ray, tmp_path):
    calls = tmp_path / "calls"
    calls.mkdir()
    configs = [{"x": x, "calls": str(calls)} for x in (3, 1, 4)]
    store = tmp_path / "store"
    key = lambda c: f"x{c['x']}"  # noqa: E731
    results = run_tasks(count_call, configs, store=store, key=key, progress=False)
    assert [r["square"] for r in results] == [9, 1, 16]
    assert (store / "x4" / "note.txt").read_bytes() == b"x=4"
    assert "files" not in results[0]
    stored = json.loads((store / "x3" / RESULT_FILE).read_text())
    assert stored["config"] == configs[0] and stored["result"] == {"square": 9}

    again = run_tasks(count_call, configs + [{"x": 5, "calls": str(calls)}], store=store,
                      key=key, progress=False)
    assert [r["square"] for r in again] == [9, 1, 16, 25]
    assert [calls_of(calls, x) for x in (3, 1, 4, 5)] == [1, 1, 1, 1]

    with pytest.raises(ValueError, match="x3.*another configuration"):
        run_tasks(count_call, [{"x": 3, "calls": str(calls), "extra": 1}], store=store,
                  key=key, progress=False)


def test_failed_tasks_are_named_and_the_others_kept(embedded_ray, tmp_path):
    calls = tmp_path / "calls"
    calls.mkdir()
    configs = [{"x": x, "calls": str(calls)} for x in (1, -7, 6)]
    with pytest.raises(TaskError, match=r"1 task\(s\) failed: .*negative x -7") as info:
        run_tasks(count_call, configs, store=tmp_path / "store", progress=False)
    assert len(info.value.failures) == 1
    assert len(list((tmp_path / "store").glob(f"*/{RESULT_FILE}"))) == 2


def test_a_killed_run_resumes_without_redoing_finished_tasks(embedded_ray, tmp_path):
    calls = tmp_path / "calls"
    calls.mkdir()
    (calls / "hold").touch()
    store = tmp_path / "store"
    configs = [{"x": x, "calls": str(calls)} for x in (0, 1, 2)]
    script = tmp_path / "driver.py"
    script.write_text(textwrap.dedent(f"""
        import json, sys
        sys.path.insert(0, {str(HERE)!r})
        from test_sweep_ray import count_call
        from br2lab.learning.runner import run_tasks
        run_tasks(count_call, json.loads(sys.argv[1]), store={str(store)!r},
                  key=lambda c: f"x{{c['x']}}", num_cpus=0.5, progress=False)
    """))
    driver = subprocess.Popen([sys.executable, str(script), json.dumps(configs)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    try:
        deadline = time.monotonic() + 600          # a ceiling: Ray starts slowly on a busy machine
        while not all((store / f"x{x}" / RESULT_FILE).exists() for x in (0, 1)):
            assert driver.poll() is None, "the driver ended before it was killed"
            assert time.monotonic() < deadline, "tasks 0 and 1 did not finish in 600 s"
            time.sleep(0.2)
        while calls_of(calls, 2) == 0:  # task 2 is running, held
            assert time.monotonic() < deadline, "task 2 never started"
            time.sleep(0.2)
        os.killpg(driver.pid, signal.SIGKILL)
        driver.wait(timeout=30)
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
    assert not (store / "x2" / RESULT_FILE).exists()
    finished = {x: (store / f"x{x}" / RESULT_FILE).stat().st_mtime_ns for x in (0, 1)}
    (calls / "hold").unlink()

    results = run_tasks(count_call, configs, store=store, key=lambda c: f"x{c['x']}",
                        progress=False)
    assert [r["square"] for r in results] == [0, 1, 4]
    assert [calls_of(calls, x) for x in (0, 1, 2)] == [1, 1, 2]
    assert {x: (store / f"x{x}" / RESULT_FILE).stat().st_mtime_ns for x in (0, 1)} == finished


def test_tiny_sweep_trains_what_br2lab_train_trains(embedded_ray, tmp_path, capsys):
    out = tmp_path / "tiny.json"
    argv = ["sweep", "--preset", "paper", "--seeds", "0-1", "--episodes", "200", "--loads",
            "0,18", "--trajectories", "200", "--json", str(out), "--quiet"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "paper" in printed and "wrote" in printed
    sweep = json.loads(out.read_text())
    trials = {t["trial"]: t for t in sweep["trials"]}
    assert sorted(trials) == ["paper-s0", "paper-s1"]
    directory = tmp_path / "tiny"
    model = load_model().model
    for seed in (0, 1):
        trial = trials[f"paper-s{seed}"]
        policy = load_policy(trial["trial"], model=model, directory=directory)
        assert policy.card["seed"] == seed and policy.card["evaluation"]["trajectories"] == 200
        assert set(trial["loads"]) == {"0", "18"} and trial["train_seconds"] > 0
        plain = tmp_path / f"plain-s{seed}"
        assert main(["train", "--preset", "paper", "--seed", str(seed), "--episodes", "200",
                     "--no-evaluate", "--quiet", "--out", str(plain),
                     "--checkpoint", str(tmp_path / f"plain-s{seed}.pt")]) == 0
        digest = hashlib.sha256((plain / "weights.pt").read_bytes()).hexdigest()
        assert trial["weights_sha256"] == digest == policy.card["weights_sha256"]
    assert trials["paper-s0"]["weights_sha256"] != trials["paper-s1"]["weights_sha256"]
    summary = sweep["summary"]["paper"]
    assert summary["seeds"] == [0, 1]
    rates = [trials[f"paper-s{s}"]["loads"]["0"]["success_rate"] for s in (0, 1)]
    assert summary["loads"]["0"]["success_rate"]["mean"] == pytest.approx(sum(rates) / 2)
    assert (directory / "spread.png").stat().st_size > 0

    # the same command again finds every trial done: nothing is retrained
    stamps = {p: p.stat().st_mtime_ns for p in directory.glob(f"*/{RESULT_FILE}")}
    assert main(argv) == 0
    assert {p: p.stat().st_mtime_ns for p in directory.glob(f"*/{RESULT_FILE}")} == stamps
    assert json.loads(out.read_text())["trials"] == sweep["trials"]
