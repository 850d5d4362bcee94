"""The command line says what br2lab is and which version it is; every option explains itself."""

from __future__ import annotations

import argparse

import pytest

import br2lab
from br2lab.cli import build_parser, main


def test_version_and_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"br2lab {br2lab.__version__}"
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "soft continuum arm" in out and "``" not in out     # for a user, not a developer


def _options(parser: argparse.ArgumentParser, path: str = "br2lab"):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _options(sub, f"{path} {name}")
        elif action.option_strings and action.dest != "help":
            yield path, action


def test_every_option_of_every_command_has_help():
    missing = [f"{path} {action.option_strings[0]}" for path, action in _options(build_parser())
               if not action.help]
    assert missing == []


def test_resume_without_a_service_is_a_clear_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["resume", "7", "--url", "http://127.0.0.1:9", "--token", "t"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--url: the service at http://127.0.0.1:9 did not answer" in err
    assert "Traceback" not in err
