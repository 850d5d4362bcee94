"""Every other file the service reads from a folder a user can drop files into is read as a
model file is (issue 18, item 4): the token in the data folder, the rig file and the
calibration tables it names, the tip tables in the cache. A FIFO there held the start (or the
first plan) for ever, a link to ``/dev/zero`` read for ever, and a token file that is a link
could be a file another user writes: now each is a regular file within a size, or refused
(the token made anew), never a hang. (Model files: test_service_model_files.py; policies:
test_service_policies.py.)"""

from __future__ import annotations

import os
import stat

import pytest

from br2bridge.calibration import CalibrationError, TableCalibration
from br2lab.physics.workspace import Lattice, load_workspace
from br2lab.rig.rigfile import RigFileError, load_rig
from br2lab.runs.store import TOKEN_FILE
from br2lab.service.settings import token_in
from tests.br2 import br2_model

pytestmark = pytest.mark.timeout(120)


def hostile(path, kind: str, tmp_path) -> None:
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "zero":
        path.symlink_to("/dev/zero")
    elif kind == "link":           # mode 0600: a token file but for being a link
        (tmp_path / "someone-elses").write_text("a token another user knows\n")
        (tmp_path / "someone-elses").chmod(0o600)
        path.symlink_to(tmp_path / "someone-elses")
    elif kind == "huge":
        with open(path, "wb") as f:
            f.truncate(50 << 20)
        path.chmod(0o600)


@pytest.mark.parametrize("kind", ["fifo", "zero", "link", "huge"])
def test_a_token_file_that_is_not_a_regular_file_of_its_own_is_made_anew(tmp_path, kind):
    folder = tmp_path / "data"
    folder.mkdir()
    path = folder / TOKEN_FILE
    hostile(path, kind, tmp_path)
    token = token_in(folder)
    assert 20 < len(token) < 100 and token != "a token another user knows"
    info = os.lstat(path)
    assert stat.S_ISREG(info.st_mode) and info.st_mode & 0o077 == 0
    assert path.read_text().strip() == token == token_in(folder)
    if kind == "link":
        assert (tmp_path / "someone-elses").read_text() == "a token another user knows\n"


@pytest.mark.parametrize("kind", ["fifo", "zero", "huge"])
def test_a_rig_file_that_is_not_a_regular_file_is_refused_naming_it(tmp_path, kind):
    path = tmp_path / "rig.toml"
    hostile(path, kind, tmp_path)
    with pytest.raises(RigFileError, match=r"rig\.toml: .*(regular file|larger than)"):
        load_rig(path)


@pytest.mark.parametrize("kind", ["fifo", "zero", "huge"])
def test_a_calibration_table_that_is_not_a_regular_file_is_refused_by_its_field(tmp_path,
                                                                               kind):
    hostile(tmp_path / "bend.csv", kind, tmp_path)
    rig = tmp_path / "rig.toml"
    rig.write_text('name = "t"\n[channels.bend]\nlimit_kpa = 100.0\ncalibration = "bend.csv"\n')
    with pytest.raises(RigFileError,
                       match=r"channels\.bend\.calibration .*(regular file|larger than)"):
        load_rig(rig)
    with pytest.raises(CalibrationError, match="regular file|more than"):   # the bridge too
        TableCalibration.from_csv(str(tmp_path / "bend.csv"))


def test_a_rig_file_named_through_a_link_is_still_read(tmp_path):
    (tmp_path / "real.toml").write_text('name = "linked"\n')
    (tmp_path / "rig.toml").symlink_to(tmp_path / "real.toml")
    assert load_rig(tmp_path / "rig.toml").name == "linked"


@pytest.mark.parametrize("kind", ["fifo", "zero"])
def test_a_tip_table_in_the_cache_that_is_not_a_regular_file_is_solved_again(tmp_path, kind):
    model = br2_model()
    lattice = Lattice.from_arm(model.arm).resized({"bend": 4, "rot": 3})
    first = load_workspace(model, 0.0, lattice, cache_dir=tmp_path)
    [table] = list(tmp_path.glob("*.npz"))
    table.unlink()
    hostile(table, kind, tmp_path)
    again = load_workspace(model, 0.0, lattice, cache_dir=tmp_path)
    assert not again.cached and (again.tips_m == first.tips_m).all()
