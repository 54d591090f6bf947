"""Residual figure (evaluation/plots.py): the PNG is written and shows the table's data.

The figure object is captured when it is saved, so the test reads what was drawn
(line data, labels, flagged points, shading) instead of comparing pixels.
"""

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.image import imread

from mocap2joints.angles import JointAngleTable
from mocap2joints.evaluation.plots import plot_residuals


def _table(rng, T=200):
    t = np.arange(T) / 100.0
    rms = rng.uniform(0.1, 1.0, T)
    quality = {"rms_mm": rms, "max_mm": rms + rng.uniform(0, 2, T),
               "converged": np.ones(T, bool), "filled": np.zeros(T, int)}
    quality["converged"][[10, 50, 51]] = False
    quality["filled"][100:120] = 2
    return JointAngleTable(np.zeros((T, 1)), ("J",), t, quality, {"source": "trial.c3d"})


@pytest.fixture
def saved(monkeypatch):
    figs = []
    orig = Figure.savefig

    def spy(self, *args, **kwargs):
        figs.append(self)
        return orig(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    return figs


def test_residual_figure_contents(rng, tmp_path, saved):
    table = _table(rng)
    out = tmp_path / "fig" / "residuals.png"
    out.parent.mkdir()
    plot_residuals(table, out)
    assert sorted(p.name for p in out.parent.iterdir()) == ["residuals.png"]  # no temp left
    img = imread(out)
    assert img.shape[:2] == (round(3.2 * 110), 9 * 110)  # figsize x dpi
    (fig,) = saved
    (ax,) = fig.axes
    assert ax.get_xlabel() == "time [s]" and ax.get_ylabel() == "marker residual [mm]"
    assert ax.get_title() == "trial.c3d"
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_array_equal(lines["RMS marker residual"].get_ydata(), table.quality["rms_mm"])
    np.testing.assert_array_equal(lines["max marker residual"].get_xdata(), table.time)
    flagged = lines["not converged / flagged"]
    np.testing.assert_array_equal(flagged.get_xdata(), table.time[[10, 50, 51]])
    np.testing.assert_array_equal(flagged.get_ydata(), table.quality["rms_mm"][[10, 50, 51]])
    legend = [tx.get_text() for tx in ax.get_legend().get_texts()]
    assert "uses filled markers" in legend  # the shaded filled-marker frames
    assert ax.get_ylim()[0] == 0


def test_clean_trial_has_no_flag_or_shading(rng, tmp_path, saved):
    table = _table(rng)
    table.quality["converged"][:] = True
    table.quality["filled"][:] = 0
    plot_residuals(table, tmp_path / "r.png", title="clean")
    (fig,) = saved
    (ax,) = fig.axes
    assert ax.get_title() == "clean"
    legend = [tx.get_text() for tx in ax.get_legend().get_texts()]
    assert legend == ["max marker residual", "RMS marker residual"]
