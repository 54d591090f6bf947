"""Every exported name resolves; the CLI lists every subcommand with a description."""

import subprocess
import sys

import pytest

import mocap2joints
from mocap2joints.cli import COMMANDS, build_parser, main


@pytest.mark.parametrize("name", mocap2joints.__all__)
def test_exported_name_resolves(name):
    assert getattr(mocap2joints, name) is not None


def test_unknown_attribute_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mocap2joints.nope  # noqa: B018


def test_every_subcommand_is_available_with_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMANDS)
    text = parser.format_help()
    for name in COMMANDS:
        assert name in text
    for action in sub._choices_actions:
        assert action.help and len(action.help.splitlines()) == 1


def test_module_entry_point_and_no_command():
    out = subprocess.run([sys.executable, "-m", "mocap2joints", "--help"], capture_output=True,
                         text=True, check=True).stdout
    assert "convert" in out and "demo" in out
    assert main([]) == 2


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    rc = main(["convert", str(tmp_path / "missing.trc"), "-o", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "missing.trc" in err
    assert not (tmp_path / "o.csv").exists()
