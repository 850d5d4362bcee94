"""The lattice, the tip tables per load, their disk cache and the nearest-point queries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from br2lab.cli import main
from br2lab.physics.arm import load_arm
from br2lab.physics.model import RodModel
from br2lab.physics.workspace import (
    Lattice,
    cache_key,
    compute_workspace,
    load_workspace,
    load_workspaces,
    sample_pressures,
    sampled_workspace,
)
from br2lab.units import KPA_PER_PSI
from tests.br2 import BEND_MAX_KPA, ROT_MAX_KPA

BR2 = load_arm("br2")
PAPER = Lattice.from_arm(BR2)


def small(bend: int, rot: int, **spans) -> Lattice:
    return PAPER.resized({"bend": bend, "rot": rot}, spans)


def kpa(bend, rot1=0.0, rot2=0.0):
    return np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=float)
                                          for v in (bend, rot1, rot2))), axis=-1)


def test_paper_lattice_matches_its_psi_steps_and_never_exceeds_a_limit():
    lattice = PAPER
    assert lattice.shape == (51, 29) and lattice.size == 1479 and lattice.n_sheets == 2
    bend, rot = (a.values_kpa for a in lattice.axes)
    np.testing.assert_allclose(bend, np.arange(51) * 0.5 * KPA_PER_PSI, rtol=1e-4)
    np.testing.assert_allclose(rot, np.arange(29) * 1.0 * KPA_PER_PSI, rtol=1e-4)
    assert bend.max() == BEND_MAX_KPA and rot.max() == ROT_MAX_KPA
    # the paper's action sizes are exactly 1, 2 and 4 lattice steps
    for value, steps in ((3.45, 1), (6.89, 2), (13.79, 4)):
        assert abs(steps * lattice.axes[0].step_kpa - value) < 0.01
    for value, steps in ((6.89, 1), (13.79, 2), (27.57, 4)):
        assert abs(steps * lattice.axes[1].step_kpa - value) < 0.01
    assert [lattice.sheet_label(s) for s in (0, 1)] == ["rot1", "rot2"]
    assert lattice.mirror is not None and lattice.mirror.axis == "rot"
    assert lattice.hash() == "e7b5a8ff191d447e"        # the paper's lattice, as ever
    assert Lattice.from_arm(load_arm("br2-two-segment")) is None


def test_indices_and_pressures_round_trip():
    lattice = PAPER
    i_bend, i_rot, sheet = np.meshgrid(np.arange(51), np.arange(29), [0, 1], indexing="ij")
    index = np.stack([i_bend, i_rot], axis=-1)
    pressures = lattice.pressures(index, sheet)
    assert pressures.shape == (51, 29, 2, 3)
    back, back_sheet = lattice.indices(pressures)
    # at rot = 0 both sheets are one physical point, reported as sheet 0
    np.testing.assert_array_equal(back, index)
    np.testing.assert_array_equal(back_sheet, np.where(i_rot > 0, sheet, 0))
    flat = lattice.flat(index, sheet)
    assert sorted(flat.ravel()) == list(range(2 * lattice.size))
    got, got_sheet = lattice.unflat(flat)
    np.testing.assert_array_equal(got, index)
    np.testing.assert_array_equal(got_sheet, sheet)
    # the paper's Table II pressures lie on the lattice
    index, _ = lattice.indices(kpa([48.26, 151.68, 158.58, 124.1], [55.15, 0, 103.42, 124.1]))
    assert list(index[:, 0]) == [14, 44, 46, 36] and list(index[:, 1]) == [8, 0, 15, 18]


@pytest.mark.parametrize("call, match", [
    (lambda lat: lat.indices(kpa(1.0)), "not on the lattice"),
    (lambda lat: lat.indices(kpa(10.34, 6.89, 6.89)), "rot1_kpa and rot2_kpa"),
    (lambda lat: lat.pressures([51, 0]), "axis bend"),
    (lambda lat: lat.pressures([0, -1]), "axis rot"),
    (lambda lat: lat.pressures([0, 0], 2), "sheet"),
    (lambda lat: lat.pressures([0, 0, 0]), "2 axes"),
])
def test_lattice_refuses_bad_indices(call, match):
    with pytest.raises(ValueError, match=match):
        call(PAPER)


def test_lattice_refuses_a_span_past_the_limits():
    with pytest.raises(ValueError, match="max_kpa"):
        PAPER.resized(max_kpa={"bend": 180.0})
    with pytest.raises(ValueError, match="count"):
        PAPER.resized({"rot": 1})
    with pytest.raises(ValueError, match="no axis 'twist'"):
        PAPER.resized({"twist": 3})
    assert PAPER.with_payload(PAPER.payload()) == PAPER
    with pytest.raises(ValueError, match="bend_count"):
        PAPER.with_payload({"bend_count": 51})


def test_workspace_holds_both_mirrored_sheets_and_answers_nearest_queries():
    lattice = small(11, 8)
    workspace = compute_workspace(RodModel(BR2), 9.0, lattice)
    assert workspace.tips_m.shape == (2, 11, 8, 3)
    np.testing.assert_allclose(workspace.tips_m[1], workspace.tips_m[0] * [1, -1, 1], atol=1e-10)
    flat = lattice.flat([7, 3], 1)
    target = workspace.points[flat] + [0.002, 0.0, 0.0]
    index, distance = workspace.nearest(target)
    assert int(index) == flat and abs(float(distance) - 0.002) < 1e-3
    assert workspace.reachable(target, tol_m=0.005)
    assert not workspace.reachable([0.0, 0.0, 0.0], tol_m=0.01)
    np.testing.assert_allclose(workspace.tip(*lattice.unflat(flat)), workspace.points[flat])
    on_sheet, _ = workspace.nearest_on_sheet(workspace.tips_m[0][7, 3], sheet=0)
    assert list(on_sheet) == [7, 3]
    with pytest.raises(ValueError, match="target_m"):
        workspace.nearest([np.nan, 0.0, 0.0])


def test_a_one_sheet_lattice_of_another_arm():
    arm = load_arm("bend-twist")
    lattice = Lattice.from_arm(arm)
    assert lattice.n_sheets == 1 and lattice.channels == ("bend", "twist")
    workspace = compute_workspace(RodModel(arm), 0.0, lattice.resized({"bend": 5, "twist": 4}))
    assert workspace.tips_m.shape == (1, 5, 4, 3)
    np.testing.assert_allclose(workspace.tips_m[0, 4, 3], RodModel(arm).tip_positions(
        [150.0, 180.0])[0], atol=1e-12)


def test_an_arm_without_a_lattice_has_a_sampled_workspace(tmp_path):
    arm = load_arm("br2-two-segment")
    kpa_ = sample_pressures(arm, 64, seed=1)
    assert len(kpa_) == 65 and np.all(kpa_[0] == 0)                 # the vented arm first
    arm.check_pressures(kpa_)                                        # within every rule
    for group in arm.exclusive:
        columns = [arm.index(c) for c in group]
        assert np.any(kpa_[:, columns[0]] > 0) and np.any(kpa_[:, columns[1]] > 0)
    model = RodModel(arm)
    first = sampled_workspace(model, 6.0, 64, seed=1, cache_dir=tmp_path)
    again = sampled_workspace(model, 6.0, 64, seed=1, cache_dir=tmp_path)
    assert not first.cached and again.cached
    np.testing.assert_array_equal(first.tips_m, again.tips_m)
    np.testing.assert_allclose(first.tips_m[5], model.tip_positions(kpa_[5], 6.0)[0], atol=1e-12)
    index, distance = first.nearest(first.tips_m[9])
    assert int(index) == 9 and float(distance) == 0.0
    with pytest.raises(ValueError, match="no \\[lattice\\]"):
        load_workspace(model, 0.0, cache_dir=tmp_path)


def test_cache_hit_miss_and_invalidation(tmp_path):
    lattice = small(6, 5)
    model = RodModel(BR2)
    first = load_workspace(model, 6.0, lattice, cache_dir=tmp_path)
    assert not first.cached and len(list(tmp_path.glob("workspace-*.npz"))) == 1
    again = load_workspace(model, 6.0, lattice, cache_dir=tmp_path)
    assert again.cached
    np.testing.assert_array_equal(again.tips_m, first.tips_m)
    # a changed parameter, load or lattice is a different key: computed anew, not read
    stiffer = RodModel(BR2.with_params({"bend_stiffness_nm2": 0.02}))
    changed = load_workspace(stiffer, 6.0, lattice, cache_dir=tmp_path)
    assert not changed.cached and np.abs(changed.tips_m - first.tips_m).max() > 1e-3
    assert not load_workspace(model, 9.0, lattice, cache_dir=tmp_path).cached
    assert not load_workspace(model, 6.0, small(6, 6), cache_dir=tmp_path).cached
    assert len({cache_key(model, 6.0, lattice), cache_key(stiffer, 6.0, lattice),
                cache_key(model, 9.0, lattice)}) == 3


def test_a_cache_file_under_another_key_is_not_taken(tmp_path):
    model = RodModel(BR2)
    load_workspace(model, 0.0, small(6, 5), cache_dir=tmp_path)
    (written,) = tmp_path.glob("workspace-*.npz")
    for lattice in (small(6, 5), small(4, 4)):          # another load; another shape too
        wanted = tmp_path / f"workspace-{cache_key(model, 9.0, lattice)}.npz"
        wanted.write_bytes(written.read_bytes())
        assert not load_workspace(model, 9.0, lattice, cache_dir=tmp_path).cached


def test_cache_keys_are_the_ones_the_tip_tables_always_had():
    model = RodModel(BR2)
    assert cache_key(model, 0.0, PAPER) == "da1a8ab7193edc7faeb6"
    assert cache_key(model, 6.0, PAPER) == "c2b610830b864ea26cc6"
    assert cache_key(model, 18.0, PAPER) == "09c97c98f05f5a0431af"
    assert small(12, 7).hash() == "d4529dc22c841137"


@pytest.mark.parametrize("damage", ["text", "empty", "truncated"])
def test_corrupt_cache_file_is_recomputed(tmp_path, damage):
    lattice = small(6, 5)
    model = RodModel(BR2)
    good = load_workspace(model, 0.0, lattice, cache_dir=tmp_path)
    (path,) = tmp_path.glob("workspace-*.npz")
    data = path.read_bytes()
    path.write_bytes({"text": b"not an npz file", "empty": b"",
                      "truncated": data[: len(data) // 2]}[damage])
    again = load_workspace(model, 0.0, lattice, cache_dir=tmp_path)
    assert not again.cached
    np.testing.assert_allclose(again.tips_m, good.tips_m)
    assert load_workspace(model, 0.0, lattice, cache_dir=tmp_path).cached   # rewritten whole


def test_progress_is_reported_per_load(tmp_path):
    seen = []
    load_workspaces(RodModel(BR2), [0, 12], small(4, 4), tmp_path,
                    progress=lambda load, ws: seen.append((load, ws.load_g)))
    assert seen == [(0.0, 0.0), (12.0, 12.0)]


@pytest.mark.slow
def test_workspace_command_prints_each_load_and_draws_the_figures(tmp_path, capsys):
    plot = tmp_path / "fig.png"
    assert main(["workspace", "--loads", "0,18", "--cache-dir", str(tmp_path),
                 "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    lines = [line.split() for line in out.splitlines() if line.strip().startswith(("0 ", "18 "))]
    assert [row[0] for row in lines] == ["0", "18"] and all(row[1] == "2958" for row in lines)
    assert plot.stat().st_size > 10_000
    assert main(["workspace", "--loads", "0", "--cache-dir", str(tmp_path)]) == 0
    assert "cached" in capsys.readouterr().out


@pytest.mark.parametrize("loads, message", [("0,x", "expected numbers"), ("99", "load_g")])
def test_workspace_command_refuses_bad_loads_with_status_2(tmp_path, capsys, loads, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["workspace", "--loads", loads, "--cache-dir", str(tmp_path)])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_workspace_command_takes_the_arm_and_its_nominal_model(tmp_path, capsys, monkeypatch):
    """``--arm NAME`` (or ``$BR2LAB_ARM``) picks the arm and its nominal model; a model file
    of another arm is refused naming both (exit 2); an arm without a lattice gets its sampled
    workspace, and no lattice figures."""
    assert main(["workspace", "--arm", "bend-twist", "--loads", "0",
                 "--cache-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "model nominal e35edaf76bfe26ae  arm bend-twist" in out
    assert [line.split()[1] for line in out.splitlines() if line.strip().startswith("0 ")] \
        == ["589"]                                          # 31 x 19, one sheet
    monkeypatch.setenv("BR2LAB_ARM", "bend-twist")
    assert main(["workspace", "--loads", "0", "--cache-dir", str(tmp_path)]) == 0
    assert "arm bend-twist" in capsys.readouterr().out
    nominal_file = str(Path(__file__).resolve().parents[2] / "models" / "nominal.json")
    with pytest.raises(SystemExit) as exit_info:
        main(["workspace", "--model", nominal_file, "--loads", "0", "--cache-dir",
              str(tmp_path)])
    assert exit_info.value.code == 2
    assert "is a model of arm br2 (02656f7736d4dbc8), not of arm bend-twist" in \
        capsys.readouterr().err
    monkeypatch.delenv("BR2LAB_ARM")
    assert main(["workspace", "--model", nominal_file, "--loads", "0", "--cache-dir",
                 str(tmp_path)]) == 0
    assert "d5ddb5809bef6460  arm br2 " in capsys.readouterr().out
    assert main(["workspace", "--arm", "br2-two-segment", "--loads", "0", "--cache-dir",
                 str(tmp_path), "--plot", str(tmp_path / "x.png")]) == 2
    assert "arm br2-two-segment has no [lattice]" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["workspace", "--arm", "nope", "--loads", "0", "--cache-dir", str(tmp_path)])
    assert exit_info.value.code == 2 and "arm 'nope' is not known" in capsys.readouterr().err
