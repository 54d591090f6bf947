"""Malformed URDFs: one-line ModelError (exit 2), never a segfault or a C++ print.

The all-fixed URDF segfaulted `convert` (exit 139); a joint loop, a mimic joint and a
non-UTF-8 file are refused by name.  The CLI cases run in a subprocess, so that a
segfault shows as a return code and C-level stderr prints are seen.
"""

import subprocess
import sys

import pytest
from conftest import TINY_URDF, tiny_markerset

from mocap2joints.errors import ModelError
from mocap2joints.kinematics.model import HandModel, load_model
from mocap2joints.resources import sample_data_dir

TRIAL = sample_data_dir() / "trials" / "S1_g001.c3d"
LIMIT = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'


def _robot(*joints, links=("base", "l1", "l2")):
    body = "".join(f'<link name="{lk}"/>' for lk in links)
    for name, kind, parent, child, extra in joints:
        body += (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/>'
                 f'<child link="{child}"/><axis xyz="0 1 0"/>{LIMIT if kind != "fixed" else ""}'
                 f"{extra}</joint>")
    return f'<?xml version="1.0"?><robot name="t">{body}</robot>'


CASES = {
    "all fixed": (_robot(("j1", "fixed", "base", "l1", ""), ("j2", "fixed", "l1", "l2", "")),
                  "no joint moves"),
    "two parents": (_robot(("j1", "revolute", "base", "l1", ""), ("j2", "revolute", "l1", "l2", ""),
                           ("j3", "revolute", "l2", "l1", "")), "child of two joints"),
    "loop": (_robot(("a", "revolute", "l2", "l1", ""), ("b", "revolute", "l1", "l2", "")),
             "loop through links"),
    "mimic": (_robot(("j1", "revolute", "base", "l1", ""),
                     ("j2", "revolute", "l1", "l2", '<mimic joint="j1" multiplier="1"/>')),
              "mimic joint"),
    "unknown link": (_robot(("j1", "revolute", "base", "lx", "")), "does not define"),
    "two roots": (_robot(("j1", "revolute", "base", "l1", "")), "one root link"),
    "entity": ('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaa">]><robot name="&a;"/>',
               "DOCTYPE"),
    "zero axis": (TINY_URDF.replace('<axis xyz="0 1 0"/>', '<axis xyz="0 0 0"/>', 1), "axis"),
    "not xml": ("<robot><link", "not valid XML"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_urdf_is_a_model_error(case):
    text, words = CASES[case]
    with pytest.raises(ModelError) as ei:
        HandModel(text, tiny_markerset(), source="t.urdf")
    assert words in str(ei.value) and "\n" not in str(ei.value)


def test_non_utf8_urdf(tmp_path):
    f = tmp_path / "h.urdf"
    f.write_bytes(TINY_URDF.replace("tiny", "t\xefny").encode("latin-1"))
    with pytest.raises(ModelError, match=r"not UTF-8 text \(byte 0xef"):
        load_model(f, tiny_markerset())


def test_tiny_model_still_loads():
    assert HandModel(TINY_URDF, tiny_markerset()).n_dof == 2


def test_urdfdom_prints_are_folded_into_the_message(capfd):
    with pytest.raises(ModelError) as ei:
        HandModel(TINY_URDF.replace('lower="-0.5"', 'lower="x"'), tiny_markerset())
    msg = str(ei.value)
    assert "\n" not in msg and "is not a valid float" in msg  # what urdfdom printed on fd 2
    assert "not a valid float" not in capfd.readouterr().err


def test_cli_all_fixed_urdf_one_line_no_crash(tmp_path):
    urdf = tmp_path / "m.urdf"
    urdf.write_text(CASES["all fixed"][0])
    ms = tmp_path / "ms.yaml"
    ms.write_text(tiny_markerset().to_yaml())
    r = subprocess.run([sys.executable, "-m", "mocap2joints", "convert", str(TRIAL), "--model",
                        str(urdf), "--markers", str(ms), "-o", str(tmp_path / "o.csv")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "o.csv").exists()
