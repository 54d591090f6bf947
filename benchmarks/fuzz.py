"""Longer fuzz sweep: the CI fuzz suite's targets with many more cases and seeds.

Run: ``python benchmarks/fuzz.py [--cases 300] [--seed 1] [--targets trc,c3d,...]``.

For every target (``tests/fuzzing.py``: each marker format, marker sets, URDFs, hand
parameters, manifests, H / R / readings) it runs ``--cases`` mutated copies of a
valid input through the command that reads it and prints, per target, how many
cases ended in exit 0 (sane output), 1 / 2 (one-line error) and how many broke the
contract (exit 3, a signal, a hang, a multi-line message, a changed input), with
the first failures.  There is no baseline to run side by side: the figure of merit
is the number of contract violations (0), and the CI suite's own run
(``tests/test_fuzz.py``, ~300 cases) is the reference size.  Exit code 1 when any
case failed.
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _machine import cpu_model  # noqa: E402
from fuzzing import TARGETS, make_seeds, report, run_target  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=300, help="cases per target")
    ap.add_argument("--seed", type=int, default=1, help="mutation seed (CI uses 20261215)")
    ap.add_argument("--targets", default=",".join(TARGETS),
                    help=f"comma-separated subset of {','.join(TARGETS)}")
    args = ap.parse_args()
    targets = [t.strip() for t in args.targets.split(",") if t.strip()]
    unknown = sorted(set(targets) - set(TARGETS))
    if unknown:
        ap.error(f"unknown targets {', '.join(unknown)}")
    print(f"machine   : {platform.platform()}, {cpu_model()}, python "
          f"{platform.python_version()}")
    print(f"cases     : {args.cases} per target, seed {args.seed}")
    failed = 0
    total = 0
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="m2j-fuzz-") as tmp:
        seeds = make_seeds(Path(tmp) / "seeds")
        print(f"{'target':<14} {'exit 0':>7} {'exit 1':>7} {'exit 2':>7} {'broken':>7} "
              f"{'cases/s':>8}")
        for kind in targets:
            t0 = time.perf_counter()
            results = run_target(kind, seeds, args.cases, Path(tmp) / kind, seed=args.seed)
            dt = time.perf_counter() - t0
            codes = Counter(r.code for r in results if not r.problems)
            broken = sum(bool(r.problems) for r in results)
            failed += broken
            total += len(results)
            print(f"{kind:<14} {codes[0]:>7} {codes[1]:>7} {codes[2]:>7} {broken:>7} "
                  f"{len(results) / dt:>8.1f}")
            if broken:
                print("  " + report(results, limit=5).replace("\n", "\n  "))
    print(f"total     : {total} cases, {failed} contract violations, "
          f"{time.perf_counter() - t_all:.0f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
