import numpy as np
import pandas as pd
import pytest
from conftest import random_postures

from mocap2joints.conventions import DEFAULT_GLOVE_DOFS, DOF_NAMES
from mocap2joints.evaluation.report import (
    dataframe_to_markdown,
    hand_chains,
    plot_dof_errors,
    plot_hands,
    plot_qq,
    tables_to_markdown,
    write_evaluation_report,
    write_report,
)
from mocap2joints.evaluation.statistics import evaluate_methods
from mocap2joints.synergy.estimators import MVE, Pinv
from mocap2joints.synergy.glove import selection_matrix, simulate_selection_glove
from mocap2joints.synergy.priors import fit_prior

PNG = b"\x89PNG"


@pytest.fixture
def evaluation(rng, hand):
    X = random_postures(hand, 200, rng)
    prior = fit_prior(X)
    Xv = random_postures(hand, 30, rng)
    H = selection_matrix(DEFAULT_GLOVE_DOFS)
    Y = simulate_selection_glove(Xv, measured=DEFAULT_GLOVE_DOFS, noise_sd_rad=0.1, rng=rng)
    est = {"mve": MVE(H, 0.01).fit(prior).predict(Y), "pinv": Pinv(H).fit().predict(Y)}
    return prior, Xv, est, evaluate_methods(Xv, est, measured=DEFAULT_GLOVE_DOFS)


def test_dataframe_to_markdown_layout_and_bold():
    df = pd.DataFrame({"a": ["x", "y|z"], "b": [1.23456789, np.nan]})
    bold = pd.DataFrame({"a": [True, False], "b": [False, False]})
    lines = dataframe_to_markdown(df, bold=bold).splitlines()
    assert lines == ["| a | b |", "|---|---|", "| **x** | 1.235 |", "| y\\|z |  |"]


def test_tables_to_markdown_has_every_dof_and_p_value(evaluation):
    *_, ev = evaluation
    md = tables_to_markdown(ev, title="noisy")
    assert md.startswith("### noisy")
    rows = [line for line in md.splitlines() if line.startswith("| ")]
    for dof in DOF_NAMES:
        label = f"{dof}*" if dof in DEFAULT_GLOVE_DOFS else dof
        assert any(r.startswith(f"| {label} |") for r in rows)
    for t in ev.dof_tests.itertuples():
        row = next(r for r in rows if r.split(" | ")[0].strip("| *") == t.dof)
        cell = row.rstrip(" |").split(" | ")[-1]
        assert cell == (t.p_text if t.significant else f"**{t.p_text}**")
    s = ev.summary.set_index("method")
    assert f"{s.at['mve', 'mean_deg']:.2f}±{s.at['mve', 'sd_deg']:.2f}" in md


def test_hand_chains_follow_the_links_and_keep_segment_lengths(hand, rng):
    q0 = hand.neutral()
    q1 = random_postures(hand, 1, rng)[0]
    c0, c1 = hand_chains(hand, q0), hand_chains(hand, q1)
    assert set(c0) == {"thumb", "index", "middle", "ring", "little"}
    T = hand.link_transforms(q1)
    np.testing.assert_allclose(c1["index"][2], T["index_middle"][:3, 3])
    for name in c0:
        np.testing.assert_allclose(c0[name][0], 0, atol=1e-12)  # starts at the palm origin
        L0 = np.linalg.norm(np.diff(c0[name], axis=0), axis=1)
        L1 = np.linalg.norm(np.diff(c1[name], axis=0), axis=1)
        np.testing.assert_allclose(L1, L0, atol=1e-12)  # rigid segments
        assert np.all(L0 > 1e-3)
    assert not np.allclose(c0["index"], c1["index"])


def test_figures_and_report_are_written_with_relative_links(evaluation, hand, tmp_path):
    prior, Xv, est, ev = evaluation
    figs = [plot_dof_errors(ev, tmp_path / "fig" / "bars.png"),
            plot_qq(prior, tmp_path / "fig" / "qq.png"),
            plot_hands(hand, Xv, est, tmp_path / "fig" / "hands.png", poses=[0, 3])]
    for f in figs:
        assert f.read_bytes()[:4] == PNG
    path = write_report(tmp_path, [("Errors", "text", figs[:1]), ("Prior", "", figs[1:])],
                        title="T", intro="hello")
    text = path.read_text()
    assert text.startswith("# T\n\nhello")
    assert "## Errors" in text and "](fig/bars.png)" in text and "](fig/hands.png)" in text
    out = write_evaluation_report(tmp_path / "ev", ev, X_true=Xv, estimates=est, prior=prior,
                                  model=hand)
    body = out.read_text()
    for name in ("dof_errors.png", "prior_qq.png", "hands.png"):
        assert f"]({name})" in body and (tmp_path / "ev" / name).read_bytes()[:4] == PNG
    back = pd.read_csv(tmp_path / "ev" / "pose_errors.csv", comment="#", index_col="id")
    np.testing.assert_allclose(back.to_numpy(), ev.pose_errors.to_numpy(), rtol=1e-12)
    no_fig = write_evaluation_report(tmp_path / "nf", ev, figures=False)
    assert ".png" not in no_fig.read_text()


def test_stick_figures_skip_nan_poses_and_add_zero_offsets(tmp_path, monkeypatch):
    """Row picks refer to the NaN-free poses; drawn angles are posture + zero offsets."""
    from mocap2joints.evaluation import report
    from mocap2joints.evaluation.statistics import evaluate_methods
    from mocap2joints.kinematics.model import load_model

    rng = np.random.default_rng(4)
    model = load_model()
    X = rng.normal(0.3, 0.1, (8, 15))
    est = {"mve": X + rng.normal(0, 0.05, X.shape), "pinv": X + rng.normal(0, 0.2, X.shape)}
    X[2, 5] = np.nan  # an excluded pose before the picks
    ev = evaluate_methods(X, est, ids=[f"p{i}" for i in range(8)])
    seen = {}

    def fake_plot(model_, Xt, estimates, path, /, *, poses, labels):
        seen.update(Xt=Xt, poses=list(poses), labels=list(labels))
        return path

    monkeypatch.setattr(report, "plot_hands", fake_plot)
    zero = np.full(15, 0.1)
    report.write_evaluation_report(tmp_path, ev, X_true=X, estimates=est, model=model,
                                   zero_offsets=zero)
    for row, label in zip(seen["poses"], seen["labels"], strict=True):
        assert label == f"id p{row}"  # the label names the row that is drawn
        np.testing.assert_allclose(seen["Xt"][row], X[row] + zero)
    assert 2 not in seen["poses"]
