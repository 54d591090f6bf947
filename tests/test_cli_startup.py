"""Start-up of one subcommand: only its options are built (issue 12).

Oracle: the full parser (every subcommand's options), which must parse the same
command line to the same namespace, and ``sys.modules`` of a fresh interpreter.
"""

import subprocess
import sys

import pytest

from mocap2joints.cli import COMMANDS, _command, build_parser


@pytest.mark.parametrize("argv, command", [
    (["convert", "t.trc", "-o", "t.csv"], "convert"),
    (["--debug", "convert", "t.trc", "-o", "t.csv"], "convert"),
    (["estimate", "r.csv", "--prior", "p.npz", "--H", "H.csv", "-o", "e.csv"], "estimate"),
    (["--help"], None),
    ([], None),
    (["not-a-command"], None),
])
def test_the_subcommand_is_the_first_argument_that_is_not_an_option(argv, command):
    assert _command(argv) == command


@pytest.mark.parametrize("argv", [
    ["convert", "t.trc", "-o", "t.csv", "--no-filter", "--units", "rad", "--jobs", "2"],
    ["--debug", "batch", "manifest.yaml", "-o", "out"],
    ["estimate", "r.csv", "--prior", "p.npz", "--H", "H.csv", "--method", "pinv", "-o", "e.csv"],
])
def test_one_subcommand_parser_parses_like_the_full_one(argv):
    only = vars(build_parser(_command(argv)).parse_args(argv))
    full = vars(build_parser().parse_args(argv))
    assert only == full and only["command"] == argv[argv[0] == "--debug"]


def test_every_subcommand_is_still_listed():
    """``mocap2joints --help`` lists all subcommands whichever one was built in full."""
    helps = build_parser("convert").format_help()
    assert all(name in helps for name in COMMANDS)


def test_convert_does_not_build_the_estimators():
    """The convert parser does not import the estimators (``estimate``'s choices)."""
    code = ("import sys; from mocap2joints.cli import build_parser; build_parser('convert'); "
            "print('mocap2joints.synergy.estimators' in sys.modules); build_parser(); "
            "print('mocap2joints.synergy.estimators' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == ["False", "True"]
