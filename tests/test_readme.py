"""The README's tour runs as written (docs must agree with behaviour)."""

import re
import shlex
from pathlib import Path

import pytest

from mocap2joints.cli import main
from mocap2joints.resources import model_path, sample_data_dir

README = Path(__file__).resolve().parents[1] / "README.md"


def tour_commands():
    text = README.read_text()
    block = re.search(r"## A tour on the bundled data\s+```bash\n(.*?)```", text, re.S).group(1)
    cmds = []
    for line in block.splitlines():
        line = line.split("   #")[0].strip()
        if line.startswith("mocap2joints "):
            cmds.append(line)
    return cmds


def test_tour_has_the_main_commands():
    names = [c.split()[1] for c in tour_commands()]
    for expected in ("inspect", "calibrate", "convert", "batch", "prior", "groundtruth",
                     "calibrate-glove", "estimate", "evaluate"):
        assert expected in names


@pytest.mark.slow
def test_tour_runs_as_written(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    data = str(sample_data_dir())
    for cmd in tour_commands():
        cmd = cmd.replace("$D", data).replace("$MODELS", str(model_path().parent))
        argv = shlex.split(cmd)[1:]
        if argv[0] == "batch":
            argv += ["--quiet"]
        assert main(argv) == 0, cmd
    assert (tmp_path / "eval" / "report.md").is_file()
    assert (tmp_path / "g001.csv").is_file() and (tmp_path / "g001.summary.json").is_file()
    out = capsys.readouterr().out
    assert "pose error mve" in out
