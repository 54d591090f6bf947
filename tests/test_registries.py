"""CLI choices are built from the registries (estimators, filters), and stay light."""

import subprocess
import sys

import numpy as np
import pytest

from mocap2joints.cli import build_parser
from mocap2joints.synergy import estimators
from mocap2joints.synergy.estimators import ESTIMATORS, Pinv, make_estimator


def _choices(parser, command, option):
    sub = next(a for a in parser._actions if a.dest == "command")
    return list(sub.choices[command]._option_string_actions[option].choices)


def test_estimate_method_choices_are_the_estimators():
    assert list(ESTIMATORS) == ["mve", "pdfmax", "conditional", "pinv"]  # spellings kept
    assert _choices(build_parser(), "estimate", "--method") == list(ESTIMATORS)


def test_a_registered_estimator_is_a_method_choice(monkeypatch):
    class Damped(Pinv):
        """The damped pseudo-inverse under its own name."""

    monkeypatch.setitem(estimators.ESTIMATORS, "damped", Damped)
    parser = build_parser()
    assert "damped" in _choices(parser, "estimate", "--method")
    args = parser.parse_args(["estimate", "r.csv", "--prior", "p.npz", "--H", "H.csv",
                              "--method", "damped", "-o", "x.csv"])
    H = np.array([[1.0, 0.0, 1.0]])
    est = make_estimator(args.method, H, regularisation=1.0).fit()
    assert isinstance(est, Damped)
    # H^T (H H^T + 1)^-1 = H^T / 3
    np.testing.assert_allclose(est.predict(np.array([[3.0]])), [[1.0, 0.0, 1.0]], atol=1e-12)


def test_filter_choices_are_the_filters():
    from mocap2joints.preprocess.filtering import FILTERS

    parser = build_parser()
    for command in ("convert", "batch"):
        assert _choices(parser, command, "--filter") == [k for k in FILTERS if k != "none"]


def test_building_the_parser_imports_no_scipy():
    """The registries the choices come from load numpy only (``--help`` stays instant)."""
    code = ("import sys; from mocap2joints.cli import build_parser; build_parser(); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("name", ["MVE", " pinv "])
def test_make_estimator_names_case_and_blanks(name):
    assert type(make_estimator(name, np.eye(2))) is ESTIMATORS[name.strip().lower()]
