"""Command-line interface: ``mocap2joints SUBCOMMAND ...``.

Each subcommand lives in its own module under :mod:`mocap2joints.cli` and exposes
``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``; the CLI only
parses, makes one library call and writes.  Heavy libraries are imported inside
``run`` so that ``--help`` is instant.

Exit codes: 0 success, 1 partial failure (a batch with failed trials), 2 bad input
(one-line message on stderr, no traceback unless ``--debug``), 3 internal error.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import warnings

from mocap2joints import __version__
from mocap2joints._threadenv import BLAS_VARS, one_thread, restore
from mocap2joints.cli.common import add_force_option

__all__ = ["main", "COMMANDS"]

#: subcommand -> module (in the order shown by ``--help``)
COMMANDS: dict[str, str] = {
    "demo": "demo_cmd",
    "synth": "synth_cmd",
    "inspect": "inspect_cmd",
    "model": "model_cmd",
    "calibrate": "calibrate_cmd",
    "convert": "convert_cmd",
    "view": "view_cmd",
    "batch": "batch_cmd",
    "prior": "prior_cmd",
    "groundtruth": "groundtruth_cmd",
    "calibrate-glove": "glove_cmd",
    "design-glove": "design_glove_cmd",
    "estimate": "estimate_cmd",
    "evaluate": "evaluate_cmd",
}

EXIT_OK, EXIT_PARTIAL, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3


def _available():
    for name, modname in COMMANDS.items():
        try:
            mod = importlib.import_module(f".{modname}", __name__)
        except ModuleNotFoundError as exc:
            if exc.name and exc.name.endswith(modname):
                continue  # subcommand not implemented in this build
            raise
        yield name, mod


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every available subcommand.

    ``only``: the options of that subcommand alone are added (the others are listed,
    with their one-line help): what :func:`main` parses needs no more, and another
    subcommand's options would cost start-up time (``estimate`` imports the
    estimators for its ``--method`` choices).
    """
    parser = argparse.ArgumentParser(
        prog="mocap2joints",
        description="Optical hand motion capture -> 15-DoF joint angles, synergy priors and "
        "minimum-variance glove reconstruction.",
    )
    parser.add_argument("--version", action="version", version=f"mocap2joints {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in _available():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show tracebacks and debug logging")
        if only is not None and name != only:
            continue
        mod.add_arguments(p)
        if hasattr(mod, "io_paths") and "--force" not in p._option_string_actions:
            add_force_option(p)
        p.set_defaults(_run=mod.run, _io_paths=getattr(mod, "io_paths", None))
    return parser


def _command(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (its first argument not an option), if any.

    The top-level options (``--debug``, ``--version``, ``--help``) take no value, so the
    first other argument is the subcommand; ``None`` (every subcommand's options) when
    it is not one.
    """
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in COMMANDS else None


def _message(exc: Exception) -> str:
    """The error as printed: one line, or a manifest's problem list.

    An invalid manifest (a :class:`DatasetError` with several problems) prints its
    summary line, then one indented line per problem.
    """
    from mocap2joints.errors import DatasetError, one_line

    problems = exc.problems if isinstance(exc, DatasetError) else ()
    if len(problems) < 2:
        return one_line(exc)
    head = one_line(str(exc).splitlines()[0])
    return head + "".join(f"\n  {one_line(p)}" for p in problems)


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    # one BLAS thread (a user's setting wins): numpy is not imported yet; restored on return
    saved = one_thread(BLAS_VARS)
    try:
        return _main(argv)
    finally:
        restore(saved)


def _main(argv: list[str]) -> int:
    parser = build_parser(_command(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    debug = bool(getattr(args, "debug", False))
    logging.basicConfig(level=logging.DEBUG if debug else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")

    from mocap2joints.errors import one_line

    def one_line_warning(message, category, filename, lineno, file=None, line=None):
        # a warning that escapes the library (numpy on extreme values...) stays one line
        print(f"mocap2joints {args.command}: warning: {one_line(str(message))} "
              f"({category.__name__})", file=sys.stderr)

    shown = warnings.showwarning
    warnings.showwarning = one_line_warning
    try:
        return _run(args, debug)
    finally:
        warnings.showwarning = shown


def _run(args: argparse.Namespace, debug: bool) -> int:
    """Run the subcommand, mapping exceptions to exit codes and one-line messages."""
    from mocap2joints.errors import Mocap2JointsError, one_line

    try:
        if args._io_paths is not None:
            from mocap2joints.cli.common import guard_outputs

            inputs, outputs = args._io_paths(args)
            guard_outputs(outputs, inputs, force=bool(getattr(args, "force", False)))
        return int(args._run(args) or 0)
    except Mocap2JointsError as exc:
        if debug:
            raise
        print(f"mocap2joints {args.command}: error: {_message(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # e.g. `mocap2joints inspect FILE | head`: the reader left
        # (before OSError: BrokenPipeError is one of its subclasses)
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error while Python flushes stdout
        return EXIT_OK
    except OSError as exc:  # the environment: read-only folder, full disk, path is a file
        if debug:
            raise
        print(f"mocap2joints {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"mocap2joints {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - last-resort, one line unless --debug
        if debug:
            raise
        print(f"mocap2joints {args.command}: internal error: {one_line(exc)} "
              "(re-run with --debug for a traceback and please report it)", file=sys.stderr)
        return EXIT_INTERNAL
