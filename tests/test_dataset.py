import re
from pathlib import Path

import pytest

from mocap2joints.dataset.manifest import COLUMNS, TrialSpec, load_dataset
from mocap2joints.errors import DatasetError


def _touch(root: Path, *names: str) -> None:
    for n in names:
        p = root / n
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("placeholder\n")


def _write_csv(root: Path, rows: list[str], header: str = ",".join(COLUMNS)) -> None:
    (root / "manifest.csv").write_text("\n".join([header, *rows]) + "\n")


def test_valid_csv_manifest(tmp_path):
    _touch(tmp_path, "a/ref.c3d", "a/g1.c3d", "b/ref.trc", "b/v1.c3d", "b/v1_glove.csv",
           "ms/tipmid.yaml")
    _write_csv(tmp_path, [
        "# a comment line",
        "A,A_ref,a/ref.c3d,reference,,,,",
        "",
        "A,A_g1,a/g1.c3d,grasp,mug,,,",
        "B,B_ref,b/ref.trc,reference,,,ms/tipmid.yaml,",
        "B,B_v1,b/v1.c3d,validation,ball,b/v1_glove.csv,,",
    ])
    ds = load_dataset(tmp_path)
    assert [t.trial for t in ds.trials] == ["A_ref", "A_g1", "B_ref", "B_v1"]
    assert [t.line for t in ds.trials] == [3, 5, 6, 7]
    assert [s.name for s in ds.subjects] == ["A", "B"]
    assert ds.subject("B").reference.trial == "B_ref"
    assert ds.subject("A").markerset is None and ds.subject("A").model is None
    # a blank markerset cell takes the subject's value from another row
    v1 = ds.trials[3]
    assert v1.markerset == tmp_path.resolve() / "ms/tipmid.yaml"
    assert v1.glove == tmp_path.resolve() / "b/v1_glove.csv"
    assert v1.file.is_absolute() and v1.object == "ball"
    assert ds.trials[1].object == "mug" and ds.trials[0].object is None
    assert [t.trial for t in ds.trials_of("grasp")] == ["A_g1"]


def test_csv_without_optional_columns(tmp_path):
    _touch(tmp_path, "r.c3d", "g.c3d")
    _write_csv(tmp_path, ["S,S_r,r.c3d,reference", "S,S_g,g.c3d,grasp"],
               header="subject,trial,file,role")
    ds = load_dataset(tmp_path)
    assert len(ds.trials) == 2 and ds.trials[1].glove is None


def test_every_problem_reported_at_once(tmp_path):
    _touch(tmp_path, "r1.c3d", "r2.c3d", "g1.c3d", "g2.c3d", "ms1.yaml", "ms2.yaml", "x.c3d")
    _write_csv(tmp_path, [
        "A,A_ref,r1.c3d,reference,,,ms1.yaml,,",            # line 2 (fine)
        "A,A_g1,missing.c3d,grasp,cup,,,,",                  # line 3: missing file
        "A,A_g1,g1.c3d,grasp,cup,,,,",                       # line 4: duplicate id
        "A,A_g2,g2.c3d,grip,cup,,,,",                        # line 5: unknown role
        "A,A_g3,x.c3d,grasp,cup,,ms2.yaml,,",                # line 6: conflicting markerset
        "B,B_g1,x.c3d,grasp,cup,nope.csv,,,",                # line 7: missing glove; B: no reference
        "C,C_r1,r1.c3d,reference,,,,,",                      # line 8
        "C,C_r2,r2.c3d,reference,,,,,",                      # line 9: second reference
        "D,bad/id,x.c3d,grasp,,,,,",                         # line 10: bad id; D: no reference
    ], header=",".join(COLUMNS) + ",comment")                # line 1: unknown column
    with pytest.raises(DatasetError) as ei:
        load_dataset(tmp_path)
    err = ei.value
    probs = err.problems
    expected = {
        1: "unknown column",
        3: "missing.c3d",
        4: "duplicate trial id 'A_g1'",
        5: "unknown role 'grip'",
        6: "conflicting markerset",
        7: "nope.csv",
        9: "2 reference trials",
        10: "bad/id",
    }
    for line, text in expected.items():
        assert any(p.startswith(f"line {line}:") and text in p for p in probs), (line, probs)
    # subjects B (line 7) and D (line 10) lack a reference trial (even though their rows
    # have other problems too)
    assert any(p.startswith("line 7:") and "'B' has no reference" in p for p in probs)
    assert any(p.startswith("line 10:") and "'D' has no reference" in p for p in probs)
    assert len(probs) == len(expected) + 2
    msg = str(err)
    assert msg.startswith(str(tmp_path.resolve() / "manifest.csv"))
    assert f"{len(probs)} problems" in msg
    assert all(p in msg for p in probs)
    assert len(msg.splitlines()) == len(probs) + 1
    lines = [int(re.match(r"line (\d+)", p).group(1)) for p in probs]
    assert lines == sorted(lines)


def test_single_problem_is_one_line(tmp_path):
    _touch(tmp_path, "r.c3d")
    _write_csv(tmp_path, ["S,S_r,r.c3d,reference,,,,", "S,S_g,gone.c3d,grasp,,,,"])
    with pytest.raises(DatasetError) as ei:
        load_dataset(tmp_path)
    assert len(ei.value.problems) == 1
    assert "\n" not in str(ei.value) and "line 3" in str(ei.value) and "gone.c3d" in str(ei.value)


def test_missing_required_column_and_empty_cells(tmp_path):
    _touch(tmp_path, "r.c3d")
    _write_csv(tmp_path, ["S,S_r,r.c3d", "S,,r.c3d"], header="subject,trial,file")
    with pytest.raises(DatasetError) as ei:
        load_dataset(tmp_path)
    assert any("missing required column(s) role" in p for p in ei.value.problems)
    _write_csv(tmp_path, ["S,S_r,r.c3d,reference", ",S_x,r.c3d,grasp"], header="subject,trial,file,role")
    with pytest.raises(DatasetError) as ei:
        load_dataset(tmp_path)
    assert ei.value.problems == ("line 3: empty required field(s) subject",)


def test_yaml_manifest_with_line_numbers(tmp_path):
    _touch(tmp_path, "r.c3d", "g.c3d", "v.c3d", "v.csv")
    (tmp_path / "manifest.yaml").write_text(
        "# trials\n"
        "- {subject: S, trial: S_r, file: r.c3d, role: reference}\n"
        "- subject: S\n"
        "  trial: S_g\n"
        "  file: g.c3d\n"
        "  role: grasp\n"
        "  object: mug\n"
        "- {subject: S, trial: S_v, file: v.c3d, role: validation, glove: v.csv}\n")
    ds = load_dataset(tmp_path)
    assert [t.trial for t in ds.trials] == ["S_r", "S_g", "S_v"]
    assert [t.line for t in ds.trials] == [2, 3, 8]
    assert ds.trials[2].glove.name == "v.csv"

    (tmp_path / "manifest.yaml").write_text(
        "trials:\n"
        "  - {subject: S, trial: S_r, file: r.c3d, role: reference, colour: red}\n"
        "  - {subject: S, trial: S_g, file: nothere.c3d, role: grasp}\n"
        "  - {subject: T, trial: T_g, file: g.c3d, role: grasp}\n")
    with pytest.raises(DatasetError) as ei:
        load_dataset(tmp_path)
    probs = ei.value.problems
    assert any(p.startswith("line 2:") and "unknown column(s) colour" in p for p in probs)
    assert any(p.startswith("line 3:") and "nothere.c3d" in p for p in probs)
    assert any(p.startswith("line 4:") and "'T' has no reference" in p for p in probs)
    assert len(probs) == 3


def test_no_manifest(tmp_path):
    with pytest.raises(DatasetError, match="no manifest.csv or manifest.yaml"):
        load_dataset(tmp_path)
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nope")
    _write_csv(tmp_path, [])
    with pytest.raises(DatasetError, match="lists no trials"):
        load_dataset(tmp_path)


def test_units_column(tmp_path):
    _touch(tmp_path, "r.csv", "g.csv", "h.csv")
    _write_csv(tmp_path, ["S,S_r,r.csv,reference,,,,,mm", "S,S_g,g.csv,grasp,,,,,",
                          "S,S_h,h.csv,grasp,,,,,millimetres"])
    ds = load_dataset(tmp_path)
    assert [t.units for t in ds.trials] == ["mm", None, "millimetres"]
    assert ds.subject("S").reference.units == "mm"
    assert [TrialSpec.from_dict(t.to_dict()) for t in ds.trials] == list(ds.trials)
    _write_csv(tmp_path, ["S,S_r,r.csv,reference,,,,,mm", "S,S_g,g.csv,grasp,,,,,furlong",
                          "S,S_h,gone.csv,grasp,,,,,parsec"])
    with pytest.raises(DatasetError) as ei:
        load_dataset(tmp_path)
    probs = ei.value.problems
    assert any(p.startswith("line 3:") and "'furlong'" in p and "mm" in p for p in probs), probs
    assert any(p.startswith("line 4:") and "'parsec'" in p for p in probs), probs
    assert any(p.startswith("line 4:") and "gone.csv" in p for p in probs), probs
    assert len(probs) == 3
    (tmp_path / "manifest.csv").unlink()
    (tmp_path / "manifest.yaml").write_text(
        "- {subject: S, trial: S_r, file: r.csv, role: reference, units: cm}\n"
        "- {subject: S, trial: S_g, file: g.csv, role: grasp, units: yards}\n")
    with pytest.raises(DatasetError) as ei:
        load_dataset(tmp_path)
    assert ei.value.problems == (ei.value.problems[0],) and "line 2:" in str(ei.value)
    assert "'yards'" in str(ei.value)
