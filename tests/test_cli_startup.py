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


_BLAS_PROBE = (
    "import json, os, sys; from mocap2joints.cli import main; "
    "rc = main(['inspect', '--json', sys.argv[1]]); "
    "from threadpoolctl import threadpool_info; "
    "blas = [p['num_threads'] for p in threadpool_info() if p['user_api'] == 'blas']; "
    "print(json.dumps({'rc': rc, 'blas': blas, "
    "'env': [os.environ.get(k) for k in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS')]}))")


@pytest.mark.parametrize("var, user, threads", [(None, None, 1), ("OPENBLAS_NUM_THREADS", "2", 2),
                                               ("OMP_NUM_THREADS", "2", 2)])
def test_a_command_runs_one_blas_thread_unless_the_user_says(var, user, threads):
    """numpy's BLAS threads only spin on this package's small matrices; a user's
    setting of any of the BLAS variables wins (OpenBLAS reads ``OMP_NUM_THREADS`` when
    ``OPENBLAS_NUM_THREADS`` is unset), and the environment is put back on return.

    Oracle: threadpoolctl's reading of the loaded BLAS library; numpy's default is one
    thread per core (on a one-core machine the first case cannot tell).
    """
    import json
    import os

    from mocap2joints.resources import sample_data_dir

    pytest.importorskip("threadpoolctl")
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    if var is not None:
        env[var] = user
    out = subprocess.run([sys.executable, "-c", _BLAS_PROBE,
                          str(sample_data_dir() / "trials" / "S1_g003.trc")],
                         capture_output=True, text=True, check=True, env=env)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["rc"] == 0 and got["blas"] and set(got["blas"]) == {threads}
    assert got["env"] == [user if var == k else None  # restored after main()
                          for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")]
