"""docs/formats.md says which version of each file format the code writes: its table is read
here and checked against the constants it names, and one file of each kind is written (or
read, for the files a lab writes) to check that it carries that version (issue 19, item 5)."""

from __future__ import annotations

import csv
import importlib
import io
import json
import re
import sqlite3

import h5py
import pytest

import br2lab
from tests.deploy.envs import REPO
from tests.service.svc import AUTH, FAST, fast_rig, make_client, wait_state

PAGE = (REPO / "docs" / "formats.md").read_text()
ROW = re.compile(r"^\| ([a-z ]+) \| ([\w./-]+) \| `([\w.]+)` \|$", re.MULTILINE)
TABLE = {name: (version, where) for name, version, where in ROW.findall(PAGE)}


def version_of(name: str) -> str:
    return TABLE[name][0]


def test_the_page_tables_every_format_and_the_code_writes_those_versions():
    assert set(TABLE) == {"release", "run store", "model file", "arm file", "rig file",
                          "run export", "policy card", "bridge configuration",
                          "bridge wire protocol"}
    for name, (version, where) in TABLE.items():
        module, _, attribute = where.rpartition(".")
        assert str(getattr(importlib.import_module(module), attribute)) == version, name


def test_the_changelog_has_this_release():
    changelog = (REPO / "CHANGELOG.md").read_text()
    assert f"## [{br2lab.__version__}]" in changelog
    assert version_of("release") == br2lab.__version__


def test_a_new_run_store_has_the_schema_on_the_page(tmp_path):
    from br2lab.runs.store import RunStore

    RunStore(tmp_path / "runs.sqlite3").close()
    with sqlite3.connect(tmp_path / "runs.sqlite3") as db:
        assert str(db.execute("PRAGMA user_version").fetchone()[0]) == version_of("run store")


def test_a_model_file_written_says_its_format_and_release(tmp_path):
    from br2lab.physics.modelfile import load_model, nominal_model_file, save_model

    path = save_model(nominal_model_file(), tmp_path / "nominal.json")
    written = json.loads(path.read_text())
    assert written["format"] == version_of("model file")
    assert written["br2lab"] == br2lab.__version__
    assert load_model(path).arm == nominal_model_file().arm            # still reads back


def test_rig_files_of_the_page_s_format_load_and_others_are_refused(tmp_path):
    from br2lab.rig.rigfile import RigFileError, load_rig, shipped_rigs

    for name in shipped_rigs():
        assert load_rig(name).format == version_of("rig file")
    path = tmp_path / "next.toml"
    path.write_text('format = "br2lab-rig/2"\n')
    with pytest.raises(RigFileError, match="format = 'br2lab-rig/2' is not 'br2lab-rig/1'"):
        load_rig(path)
    path.write_text(f'format = "{version_of("rig file")}"\n')
    assert load_rig(path).name == "sim"


def test_shipped_policy_cards_are_of_the_page_s_version():
    for card in sorted((REPO / "policies").glob("*/card.json")):
        assert str(json.loads(card.read_text())["card_version"]) == version_of("policy card")


def test_bridge_configurations_of_another_format_are_refused(tmp_path):
    from br2bridge.__main__ import ConfigError, build_parser, load_config

    path = tmp_path / "br2bridge.json"
    for fmt, ok in ((version_of("bridge configuration"), True), ("br2bridge-config/2", False)):
        path.write_text(json.dumps({"format": fmt, "zmq": "tcp://127.0.0.1:5555"}))
        args = build_parser().parse_args(["--config", str(path)])
        if ok:
            assert load_config(args)["zmq"] == "tcp://127.0.0.1:5555"
        else:
            with pytest.raises(ConfigError, match="format 'br2bridge-config/2'"):
                load_config(args)


def test_every_export_of_a_run_says_its_format_and_release(tmp_path):
    client = make_client(tmp_path, rig_path=str(fast_rig(tmp_path, "formats")))
    with client:
        reply = client.post("/runs", json={"waypoints": [[0.069, -0.012, -0.298]],
                                           "load_g": 0, "settle_s": FAST}, headers=AUTH)
        assert reply.status_code == 202, reply.text
        run_id = reply.json()["id"]
        assert wait_state(client, run_id, "done")["state"] == "done"
        document = client.get(f"/runs/{run_id}/export").json()
        assert (document["format"], document["br2lab"]) == (version_of("run export"),
                                                            br2lab.__version__)
        assert list(document)[2:] == ["run", "setpoints", "samples", "events"]
        text = client.get(f"/runs/{run_id}/export?format=csv").text
        lines = text.splitlines()
        assert lines[:2] == [f"# format: {version_of('run export')}",
                             f"# br2lab: {br2lab.__version__}"]
        rows = list(csv.DictReader(line for line in lines if not line.startswith("#")))
        assert len(rows) == len(document["setpoints"]) and rows[0]["run_id"] == str(run_id)
        hdf5 = client.get(f"/runs/{run_id}/export?format=hdf5").content
        with h5py.File(io.BytesIO(hdf5), "r") as f:
            assert f.attrs["format"] == version_of("run export")
            assert f.attrs["br2lab"] == br2lab.__version__
