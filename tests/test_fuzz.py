"""Seeded mutation fuzzing of every input format (contract: tests/fuzzing.py).

Every marker format (TRC, Qualisys TSV, wide CSV, OptiTrack Motive and Vicon Nexus CSV,
comma-separated TRC through ``inspect``; C3D in a child
interpreter, since a crash there would end the test session), marker sets and URDFs
(through ``convert``), the hand parameter file (``model``), manifests (CSV and
YAML, through ``batch`` up to its checks) and the glove matrices H, R and the
readings and the prior ``.npz`` (``estimate``).  A few hundred cases with a fixed seed; a longer sweep is
``python benchmarks/fuzz.py``.
"""

import pytest
from fuzzing import TARGETS, make_seeds, report, run_target

#: cases per target (kept small: the whole module runs in well under 40 s)
N = {"trc": 50, "qualisys": 40, "csv": 40, "c3d": 25, "motive": 20, "nexus": 20, "trc_comma": 20,
     "convert": 20, "markerset": 25, "urdf": 15, "params": 15, "manifest_csv": 20,
     "manifest_yaml": 20, "H": 25, "R": 20, "readings": 25, "prior_npz": 15, "postures": 10}


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """Valid inputs of every kind (short recordings keep `convert` cheap)."""
    return make_seeds(tmp_path_factory.mktemp("seeds"))


def test_every_target_is_fuzzed():
    assert set(N) == set(TARGETS) and sum(N.values()) >= 340


@pytest.mark.parametrize("kind", TARGETS)
def test_fuzz(seeds, tmp_path, kind):
    results = run_target(kind, seeds, N[kind], tmp_path)
    assert len(results) == N[kind]
    assert not report(results), report(results)
    if kind in ("trc", "qualisys", "csv", "c3d", "motive", "nexus", "trc_comma", "H", "R",
                "readings", "prior_npz"):
        assert any(r.code == 2 for r in results)  # the mutations do reach the checks
