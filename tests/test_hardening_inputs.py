"""Bad input files: one-line errors with exit 2, never exit 3, a hang or a silent drop.

Each case is a file a user could plausibly have (an editor's duplicated line, a
Windows-1252 export, a YAML alias bomb, a typo in a number) and the test checks the
outcome through the CLI's ``main()`` in this process: exit code 2 and one stderr
line naming the file.
"""

import time
import tracemalloc

import pytest

from mocap2joints.cli import main
from mocap2joints.errors import DatasetError, MarkerSetError
from mocap2joints.io.safeyaml import MAX_NODES, load_yaml
from mocap2joints.kinematics.markerset import load_markerset
from mocap2joints.resources import DEFAULT_MARKERSET, model_path, sample_data_dir

SAMPLE_TRIAL = sample_data_dir() / "trials" / "S1_g001.c3d"
MARKERS = model_path(DEFAULT_MARKERSET).read_text()


def _bomb(levels=9):
    lines = ['l0: &l0 ["x", "x", "x", "x", "x", "x", "x", "x", "x"]']
    for i in range(1, levels):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def test_yaml_alias_bomb_is_refused_fast_and_small(tmp_path):
    f = tmp_path / "bomb.yaml"
    f.write_text("palm: [P1, P2, P3]\n" + _bomb() + "markers: {}\n")
    assert f.stat().st_size < 1000  # 9**9 = 387 million nodes once expanded
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(MarkerSetError, match="expands to more than"):
        load_markerset(f)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert time.perf_counter() - t0 < 2.0 and peak < 20 * 2**20


def test_manifest_alias_bomb(tmp_path, one_line_exit):
    (tmp_path / "manifest.yaml").write_text(_bomb() + "trials: []\n")
    err = one_line_exit(["batch", tmp_path, "-o", tmp_path / "out", "--jobs", "0"])
    assert "expands to more than" in err and not (tmp_path / "out").exists()


def test_aliases_within_the_bound_still_work(tmp_path):
    f = tmp_path / "ok.yaml"
    f.write_text("base: &b {link: palm}\nitems: [*b, *b]\n")
    assert load_yaml(f, error=ValueError) == {"base": {"link": "palm"},
                                              "items": [{"link": "palm"}] * 2}
    assert MAX_NODES >= 10 * len(MARKERS.splitlines())  # real marker sets are far below


def test_recursive_alias_is_refused(tmp_path):
    f = tmp_path / "loop.yaml"
    f.write_text("a: &a [1, *a]\n")
    with pytest.raises(ValueError, match="expands to more than"):
        load_yaml(f, error=ValueError)


def test_duplicate_marker_key_is_an_error_naming_both_lines(tmp_path):
    lines = MARKERS.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.strip().startswith("I1:"))
    f = tmp_path / "dup.yaml"
    f.write_text("\n".join(lines[:i + 1] + [lines[i]] + lines[i + 1:]) + "\n")
    with pytest.raises(MarkerSetError) as ei:
        load_markerset(f)
    msg = str(ei.value)
    assert "duplicate key 'I1'" in msg and f"line {i + 1}" in msg and f"line {i + 2}" in msg


def test_duplicate_manifest_key(tmp_path, one_line_exit):
    (tmp_path / "manifest.yaml").write_text(
        "- {subject: S, trial: S_r, file: r.c3d, role: reference, role: grasp}\n")
    err = one_line_exit(["batch", tmp_path, "-o", tmp_path / "out", "--jobs", "0"])
    assert "duplicate key 'role'" in err


def test_yaml_syntax_error_is_one_line_with_its_place(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("palm: [P1, P2\nmarkers:\n  P1: {link: palm\n")
    with pytest.raises(MarkerSetError) as ei:
        load_markerset(f)
    assert "\n" not in str(ei.value) and "line " in str(ei.value) and "column " in str(ei.value)


@pytest.mark.parametrize(("field", "value", "words"), [
    ("weight", "heavy", "weight must be a number >= 0"),
    ("weight", "-1", "weight must be a number >= 0"),
    ("weight", ".inf", "weight must be a number >= 0"),
    ("offset", "[.nan, 0, 0]", "finite numbers"),
    ("offset", "[1e400, 0, 0]", "finite numbers"),
])
def test_bad_marker_numbers_exit_2(tmp_path, one_line_exit, field, value, words):
    lines = MARKERS.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.strip().startswith("I1:"))
    name, spec = lines[i].split(":", 1)
    spec = spec.strip().rstrip("}")
    if field == "offset":
        import re
        spec = re.sub(r"offset: \[[^\]]*\]", f"offset: {value}", spec)
        lines[i] = f"{name}: {spec}}}"
    else:
        lines[i] = f"{name}: {spec}, {field}: {value}}}"
    f = tmp_path / "ms.yaml"
    f.write_text("\n".join(lines) + "\n")
    err = one_line_exit(["convert", SAMPLE_TRIAL, "--markers", f, "-o", tmp_path / "o.csv"])
    assert words in err and "I1" in err and not (tmp_path / "o.csv").exists()


def test_non_utf8_yaml(tmp_path, one_line_exit):
    f = tmp_path / "ms.yaml"
    f.write_bytes(MARKERS.replace("# ", "# caf\xe9 ", 1).encode("cp1252"))
    err = one_line_exit(["convert", SAMPLE_TRIAL, "--markers", f, "-o", tmp_path / "o.csv"])
    assert "not UTF-8" in err and "0xe9" in err


def test_non_utf8_manifest_yaml(tmp_path, one_line_exit):
    (tmp_path / "manifest.yaml").write_bytes("- {subject: S\xe9}\n".encode("cp1252"))
    err = one_line_exit(["batch", tmp_path, "-o", tmp_path / "out", "--jobs", "0"])
    assert "not UTF-8" in err


def test_palm_not_a_list(tmp_path):
    f = tmp_path / "ms.yaml"
    f.write_text("palm: 3\nmarkers: {}\n")
    with pytest.raises(MarkerSetError, match="'palm' must be a list"):
        load_markerset(f)


def test_dataset_error_class():
    assert issubclass(DatasetError, Exception)


PARAMS = model_path("hand_params.yaml").read_text()


@pytest.mark.parametrize(("old", "new", "words"), [
    ("limits_deg: [-15, 75]", "limits_deg: [-15, 1e300]", "limits_deg must be finite"),
    ("limits_deg: [-15, 75]", "limits_deg: [-15, .nan]", "lower limit must be below"),
    ("limits_deg: [-15, 75]", "limits_deg: 7", "malformed field"),
    ("axis: [-1, 0, 0]", "axis: [-1e300, 0, 0]", "three finite numbers"),
])
def test_bad_hand_params_exit_2(tmp_path, one_line_exit, old, new, words):
    assert old in PARAMS
    f = tmp_path / "p.yaml"
    f.write_text(PARAMS.replace(old, new, 1))
    err = one_line_exit(["model", f, "-o", tmp_path / "h.urdf"])
    assert words in err and not (tmp_path / "h.urdf").exists()


def test_hand_params_huge_length(tmp_path, one_line_exit):
    import re

    m = re.search(r"(\w+): (0\.\d+)", PARAMS.split("lengths:", 1)[1])
    assert m
    f = tmp_path / "p.yaml"
    head, tail = PARAMS.split("lengths:", 1)
    f.write_text(head + "lengths:" + tail.replace(m.group(0), f"{m.group(1)}: 1e300", 1))
    err = one_line_exit(["model", f, "-o", tmp_path / "h.urdf"])
    assert "segment lengths must be in (0, 1] m" in err


def test_unknown_format_error_names_the_cli_option(tmp_path, capsys, one_line_exit):
    import shutil

    f = tmp_path / "trial.dat"
    shutil.copy(sample_data_dir() / "trials" / "S1_g003.trc", f)
    (tmp_path / "odd.dat").write_text("hello\n")
    err = one_line_exit(["inspect", tmp_path / "odd.dat"])
    assert "--input-format" in err and "fmt=" not in err.split("--input-format")[0]
    assert main(["inspect", str(f), "--input-format", "trc", "--json"]) == 0
    assert '"format": "trc"' in capsys.readouterr().out


def test_escaping_warnings_are_printed_as_one_line(capsys, monkeypatch, tmp_path):
    import warnings

    import mocap2joints.cli.model_cmd as model_cmd

    def noisy(args):
        warnings.warn("overflow encountered\n  in multiply", RuntimeWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(model_cmd, "run", noisy)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert main(["model", "-o", str(tmp_path / "x.urdf")]) == 0
    err = capsys.readouterr().err.strip()
    assert err == ("mocap2joints model: warning: overflow encountered in multiply "
                   "(RuntimeWarning)")
    assert warnings.showwarning.__name__ != "one_line_warning"  # restored after main


def test_postures_with_an_extreme_angle(tmp_path, one_line_exit):
    from mocap2joints.conventions import DOF_NAMES

    cells = [[f"t{i}", *(str(5.0 * ((i * 7 + k) % 11)) for k in range(15))] for i in range(20)]
    cells[7][3] = "-1e300"  # row 8 (line 10), column TM: overflows the covariance
    rows = [",".join(c) for c in cells]
    f = tmp_path / "postures.csv"
    f.write_text("# units: deg\ntrial," + ",".join(DOF_NAMES) + "\n" + "\n".join(rows) + "\n")
    err = one_line_exit(["prior", f, "-o", tmp_path / "p.npz"])
    assert "not plausible" in err and "line 10" in err and "column TM" in err
