"""The lattice, the tip tables per load, their disk cache and the nearest-point queries."""

from __future__ import annotations

import numpy as np
import pytest

from br2lab.cli import main
from br2lab.physics.model import BR2Model, RodParams
from br2lab.physics.workspace import (
    Lattice,
    cache_key,
    compute_workspace,
    load_workspace,
    load_workspaces,
)
from br2lab.units import BEND_MAX_KPA, KPA_PER_PSI, ROT_MAX_KPA


def test_paper_lattice_matches_its_psi_steps_and_never_exceeds_a_limit():
    lattice = Lattice()
    assert lattice.shape == (51, 29) and lattice.size == 1479
    np.testing.assert_allclose(lattice.bend_kpa, np.arange(51) * 0.5 * KPA_PER_PSI, rtol=1e-4)
    np.testing.assert_allclose(lattice.rot_kpa, np.arange(29) * 1.0 * KPA_PER_PSI, rtol=1e-4)
    assert lattice.bend_kpa.max() == BEND_MAX_KPA and lattice.rot_kpa.max() == ROT_MAX_KPA
    # the paper's action sizes are exactly 1, 2 and 4 lattice steps
    for kpa, steps in ((3.45, 1), (6.89, 2), (13.79, 4)):
        assert abs(steps * lattice.bend_step_kpa - kpa) < 0.01
    for kpa, steps in ((6.89, 1), (13.79, 2), (27.57, 4)):
        assert abs(steps * lattice.rot_step_kpa - kpa) < 0.01


def test_indices_and_pressures_round_trip():
    lattice = Lattice()
    i_bend, i_rot, half = np.meshgrid(np.arange(51), np.arange(29), [0, 1], indexing="ij")
    bend, rot1, rot2 = lattice.pressures(i_bend, i_rot, half)
    back = lattice.indices(bend, rot1, rot2)
    # at rot = 0 both halves are one physical point, reported as half 0
    for got, want in zip(back, (i_bend, i_rot, np.where(i_rot > 0, half, 0))):
        np.testing.assert_array_equal(got, want)
    flat = lattice.flat(i_bend, i_rot, half)
    assert sorted(flat.ravel()) == list(range(2 * lattice.size))
    for got, want in zip(lattice.unflat(flat), (i_bend, i_rot, half)):
        np.testing.assert_array_equal(got, want)
    # the paper's Table II pressures lie on the lattice
    i_bend, i_rot, _ = lattice.indices([48.26, 151.68, 158.58, 124.1], [55.15, 0, 103.42, 124.1])
    assert list(i_bend) == [14, 44, 46, 36] and list(i_rot) == [8, 0, 15, 18]


@pytest.mark.parametrize("call, match", [
    (lambda lat: lat.indices(1.0, 0.0), "not on the lattice"),
    (lambda lat: lat.indices(10.34, 6.89, 6.89), "one rotating"),
    (lambda lat: lat.pressures(51, 0), "i_bend"),
    (lambda lat: lat.pressures(0, -1), "i_rot"),
    (lambda lat: lat.pressures(0, 0, 2), "half"),
])
def test_lattice_refuses_bad_indices(call, match):
    with pytest.raises(ValueError, match=match):
        call(Lattice())


def test_lattice_refuses_a_span_past_the_limits():
    with pytest.raises(ValueError, match="bend_max_kpa"):
        Lattice(bend_max_kpa=180.0)
    with pytest.raises(ValueError, match="rot_count"):
        Lattice(rot_count=1)


def test_workspace_holds_both_mirrored_halves_and_answers_nearest_queries():
    lattice = Lattice(bend_count=11, rot_count=8)
    workspace = compute_workspace(BR2Model(), 9.0, lattice)
    assert workspace.tips_m.shape == (2, 11, 8, 3)
    np.testing.assert_allclose(workspace.tips_m[1], workspace.tips_m[0] * [1, -1, 1], atol=1e-10)
    flat = lattice.flat(7, 3, 1)
    target = workspace.points[flat] + [0.002, 0.0, 0.0]
    index, distance = workspace.nearest(target)
    assert int(index) == flat and abs(float(distance) - 0.002) < 1e-3
    assert workspace.reachable(target, tol_m=0.005)
    assert not workspace.reachable([0.0, 0.0, 0.0], tol_m=0.01)
    np.testing.assert_allclose(workspace.tip(*lattice.unflat(flat)), workspace.points[flat])
    with pytest.raises(ValueError, match="target_m"):
        workspace.nearest([np.nan, 0.0, 0.0])


def test_cache_hit_miss_and_invalidation(tmp_path):
    lattice = Lattice(bend_count=6, rot_count=5)
    model = BR2Model()
    first = load_workspace(model, 6.0, lattice, cache_dir=tmp_path)
    assert not first.cached and len(list(tmp_path.glob("workspace-*.npz"))) == 1
    again = load_workspace(model, 6.0, lattice, cache_dir=tmp_path)
    assert again.cached
    np.testing.assert_array_equal(again.tips_m, first.tips_m)
    # a changed parameter, load or lattice is a different key: computed anew, not read
    stiffer = BR2Model(RodParams(bend_stiffness_nm2=0.02))
    changed = load_workspace(stiffer, 6.0, lattice, cache_dir=tmp_path)
    assert not changed.cached and np.abs(changed.tips_m - first.tips_m).max() > 1e-3
    assert not load_workspace(model, 9.0, lattice, cache_dir=tmp_path).cached
    assert not load_workspace(model, 6.0, Lattice(bend_count=6, rot_count=6),
                              cache_dir=tmp_path).cached
    assert len({cache_key(model, 6.0, lattice), cache_key(stiffer, 6.0, lattice),
                cache_key(model, 9.0, lattice)}) == 3


@pytest.mark.parametrize("damage", ["text", "empty", "truncated"])
def test_corrupt_cache_file_is_recomputed(tmp_path, damage):
    lattice = Lattice(bend_count=6, rot_count=5)
    model = BR2Model()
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
    load_workspaces(BR2Model(), [0, 12], Lattice(bend_count=4, rot_count=4), tmp_path,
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
