"""No command writes over its input; existing outputs need --force; environment errors exit 2.

A read-only folder and a full disk are simulated (the tests may run as root, which
ignores permissions): the atomic writer's rename raises the OSError the kernel would.
"""

import errno

import numpy as np
import pytest

from mocap2joints.cli import main
from mocap2joints.conventions import DEFAULT_GLOVE_DOFS
from mocap2joints.io import read_markers, write_markers
from mocap2joints.io.glove import write_H, write_readings
from mocap2joints.resources import sample_data_dir
from mocap2joints.synergy.priors import fit_prior, save_prior

TRIAL = sample_data_dir() / "trials" / "S1_g001.c3d"


@pytest.fixture(scope="module")
def wide_csv(tmp_path_factory):
    f = tmp_path_factory.mktemp("in") / "trial.csv"
    write_markers(f, read_markers(TRIAL))
    return f


def test_convert_never_writes_over_its_input(wide_csv, one_line_exit):
    before = wide_csv.read_bytes()
    for extra in ([], ["--force"]):
        err = one_line_exit(["convert", wide_csv, "-o", wide_csv, *extra])
        assert "is the input" in err
    assert wide_csv.read_bytes() == before


def test_convert_output_through_another_name_of_the_input(wide_csv, tmp_path, one_line_exit):
    link = tmp_path / "alias.csv"
    link.symlink_to(wide_csv)
    err = one_line_exit(["convert", wide_csv, "-o", link, "--force"])
    assert "is the input" in err


def test_existing_output_needs_force(tmp_path, one_line_exit):
    out = tmp_path / "g.csv"
    out.write_text("my own notes\n")
    err = one_line_exit(["convert", TRIAL, "-o", out, "--no-plots"])
    assert "already exists; pass --force" in err and out.read_text() == "my own notes\n"
    assert main(["convert", str(TRIAL), "-o", str(out), "--no-plots", "--force"]) == 0
    assert out.read_text().startswith("#")


def test_output_folder_that_is_a_file(tmp_path, one_line_exit):
    (tmp_path / "plain").write_text("x")
    err = one_line_exit(["convert", TRIAL, "-o", tmp_path / "plain" / "g.csv"])
    assert "is a file, not a folder" in err


@pytest.mark.parametrize(("code", "words"), [(errno.ENOSPC, "No space left"),
                                             (errno.EACCES, "Permission denied"),
                                             (errno.EROFS, "Read-only")])
def test_environment_write_errors_are_one_line_exit_2(tmp_path, one_line_exit, monkeypatch, code, words):
    import os

    import mocap2joints.io.atomic as atomic

    def refuse(src, dst):
        raise OSError(code, os.strerror(code), str(dst))

    monkeypatch.setattr(atomic.os, "replace", refuse)
    out = tmp_path / "m.urdf"
    err = one_line_exit(["model", "-o", out])
    assert words in err and str(out) in err
    assert list(tmp_path.iterdir()) == []  # no partial output, no temporary left


def _estimate_setup(tmp_path, rng):
    X = rng.normal(size=(200, 15)) * 0.2
    save_prior(tmp_path / "PRIOR.npz", fit_prior(X))
    Y = X[:10, [2, 5, 7, 10, 13]]
    write_readings(tmp_path / "r.csv", Y, sensors=DEFAULT_GLOVE_DOFS)
    return Y


def test_estimate_never_writes_over_its_input(tmp_path, one_line_exit, rng):
    _estimate_setup(tmp_path, rng)
    r = tmp_path / "r.csv"
    before = r.read_bytes()
    err = one_line_exit(["estimate", r, "--prior", tmp_path / "PRIOR.npz", "--H",
                         "selection:TM,IM,MM,RM,LM", "-o", r, "--force"])
    assert "is the input" in err and r.read_bytes() == before
    err = one_line_exit(["estimate", r, "--prior", tmp_path / "PRIOR.npz", "--H",
                         "selection:TM,IM,MM,RM,LM", "-o", tmp_path / "PRIOR.npz"])
    assert "is the input" in err


def test_calibrate_glove_output_over_its_gt(tmp_path, one_line_exit):
    gt = tmp_path / "gt.npz"
    gt.write_bytes(b"not read")
    err = one_line_exit(["calibrate-glove", gt, "-o", gt])
    assert "is the input" in err and gt.read_bytes() == b"not read"


@pytest.mark.parametrize(("case", "words"), [
    ("inf", "not a finite number"),
    ("noise", "--noise-sd must be a number from 0"),
    ("zeroH", "all zero"),
    ("offset", "offset column"),
    ("units", "units"),
])
def test_estimate_input_validation(tmp_path, one_line_exit, rng, case, words):
    Y = _estimate_setup(tmp_path, rng)
    args = ["estimate", tmp_path / "r.csv", "--prior", tmp_path / "PRIOR.npz", "--H",
            "selection:TM,IM,MM,RM,LM", "-o", tmp_path / "o.csv"]
    if case not in ("units", "zeroH", "offset"):  # a selection H needs the readings' angle unit
        args += ["--readings-units", "rad"]
    if case == "inf":
        Y = Y.copy()
        Y[3, 1] = np.inf
        write_readings(tmp_path / "r.csv", Y, sensors=DEFAULT_GLOVE_DOFS)
    elif case == "noise":
        args += ["--noise-sd", "-1"]
    elif case in ("zeroH", "offset"):
        H = np.zeros((5, 15)) if case == "zeroH" else np.eye(5, 15)
        write_H(tmp_path / "H.csv", H, sensors=DEFAULT_GLOVE_DOFS,
                offset=None if case == "zeroH" else np.array([0, 0, np.inf, 0, 0]))
        args[5] = tmp_path / "H.csv"
    elif case == "units":
        (tmp_path / "r.csv").write_text(
            "TM,IM,MM,RM,LM\n" + "\n".join(",".join(f"{v:.6f}" for v in row) for row in Y) + "\n")
    err = one_line_exit(args)
    assert words in err and not (tmp_path / "o.csv").exists()


def test_zero_prior_covariance_is_refused(tmp_path, one_line_exit, rng):
    Y = _estimate_setup(tmp_path, rng)
    from mocap2joints.synergy.priors import load_prior

    p = load_prior(tmp_path / "PRIOR.npz")
    data = dict(np.load(tmp_path / "PRIOR.npz"))
    data["covariance"] = np.zeros_like(p.covariance)
    np.savez(tmp_path / "Z.npz", **data)
    err = one_line_exit(["estimate", tmp_path / "r.csv", "--prior", tmp_path / "Z.npz", "--H",
                         "selection:TM,IM,MM,RM,LM", "--readings-units", "rad", "-o",
                         tmp_path / "o.csv"])
    assert "covariance" in err
    del Y
