"""The README's tour runs as written and writes what it says (docs must agree with behaviour).

The bundled sample is synthetic with known truth (``truth/``): the tour's outputs are
checked against it and against independent recomputations.  Tolerances, from the
sample's 0.5 mm marker noise (48 Hz, 270 frames per trial): calibrated segment lengths
within 1 mm of the truth and within 3 of their own posterior sd (one reference pose,
extended prior, 0.3 mm placement sd: measured <= 0.80 mm, |z| <= 1.9, sd 0.43-0.87 mm); joint
angles of the converted trial within 1.5 deg RMS and every DoF within 2.5 deg RMS
(measured 0.88 and <= 1.71 deg: 0.5 mm over 20-45 mm lever arms is ~1 deg); static
postures within 1 deg RMS and 3 deg at worst (measured 0.31 and 0.85 deg: the static
mean averages 50 samples).  Recomputed quantities (prior moments, eq. 17 least
squares, pose errors, the glove design's brute-force optimum, paired tests, Holm's
adjustment, bootstrap means) agree to rounding.
"""

import json
import re
import shlex
from pathlib import Path

import numpy as np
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
    out = capsys.readouterr().out
    assert "pose error mve" in out
    truth = sample_data_dir() / "truth"
    _check_inspect(out)
    _check_calibration(tmp_path / "S1", truth)
    _check_convert(tmp_path, truth)
    postures = _check_batch(tmp_path / "out", truth)
    _check_prior_and_groundtruth(tmp_path, postures)
    _check_glove_and_estimates(tmp_path)
    _check_design_glove(tmp_path)
    _check_convert_with_prior(tmp_path, truth)
    _check_paired_evaluation(tmp_path)


# ---------------------------------------------------------------- what the tour wrote
def _csv(path):
    """(header, rows as lists of str) of a comment-headed CSV (independent of io/)."""
    rows = [ln.rstrip("\n").split(",") for ln in Path(path).open() if not ln.startswith("#")]
    return rows[0], rows[1:]


def _check_inspect(out):
    info = json.loads(out[out.index("{"):out.index("}\n") + 1])
    assert info["format"] == "c3d" and info["units"] == "mm" and info["n_frames"] == 270
    assert len(info["markers"]) == 19 and info["markers"][:3] == ["P1", "P2", "P3"]


def _check_calibration(subject, truth):
    assert sorted(p.name for p in subject.iterdir()) == ["calibration.json", "markers.yaml",
                                                         "model.urdf"]
    cal = json.loads((subject / "calibration.json").read_text())
    true = json.loads((truth / "subjects" / "S1" / "truth.json").read_text())
    lengths = [p for p in cal["parameters"] if p["kind"] == "length"]
    assert len(lengths) == 10
    for p in lengths:
        chain, segment = p["segment"].split("_", 1)
        err = abs(p["fitted"] - true["segment_lengths_m"][chain][segment])
        assert err < 1.0e-3 and err < 3 * p["sd"], (p["name"], err, p["sd"])


def _check_convert(tmp_path, truth):
    header, rows = _csv(tmp_path / "g001.csv")
    dofs = ["TR", "TA", "TM", "TI", "IA", "IM", "IP", "MM", "MP", "RA", "RM", "RP", "LA", "LM",
            "LP"]
    assert header[:16] == ["time", *dofs]
    assert {"rms_mm", "max_mm", "converged", "filled", "palm_ok"} <= set(header)
    assert "# units:" in (tmp_path / "g001.csv").read_text()
    est = np.array([[float(v) if v else np.nan for v in r[:16]] for r in rows])
    th, trows = _csv(truth / "S1_g001.csv")
    true = np.array(trows, float)
    assert est.shape == true.shape == (270, 16)
    np.testing.assert_allclose(est[:, 0], true[:, 0], atol=1e-5)  # time [s]
    err = est[:, 1:] - true[:, [th.index(d) for d in dofs]]  # [deg]
    assert np.sqrt(np.nanmean(err**2)) < 1.5
    assert np.all(np.sqrt(np.nanmean(err**2, axis=0)) < 2.5)
    # only the index distal flexion is ever undetermined: its tip marker I3 has gaps
    undetermined = np.isnan(est[:, 1:]).sum(axis=0)
    assert set(np.flatnonzero(undetermined)) <= {dofs.index("IP")}
    summary = json.loads((tmp_path / "g001.summary.json").read_text())
    assert summary["frames"] == 270 and summary["angle_units"] == "deg"
    assert summary["converged_pct"] >= 99.0
    rms = np.array([float(r[header.index("rms_mm")]) for r in rows])
    assert summary["residual_rms_mm"]["max"] == pytest.approx(rms.max(), rel=1e-9)
    assert (tmp_path / "g001.residuals.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _check_batch(out, truth):
    header, rows = _csv(out / "postures.csv")
    trials = json.loads((truth / "trials.json").read_text())
    grasps = sorted(t for t, v in trials.items() if v["role"] == "grasp")
    assert sorted(r[0] for r in rows) == grasps
    dofs = header[3:18]
    X = np.array([r[3:18] for r in rows], float)  # [deg]
    true = np.array([[trials[r[0]]["static_posture_deg"][d] for d in dofs] for r in rows])
    err = X - true
    assert np.sqrt(np.mean(err**2)) < 1.0 and np.abs(err).max() < 3.0
    _, summary = _csv(out / "summary.csv")
    assert len(summary) == len(trials) and {r[3] for r in summary} == {"ok"}
    return dofs, np.radians(X)


def _check_prior_and_groundtruth(tmp_path, postures):
    dofs, X = postures
    prior = np.load(tmp_path / "prior.npz")
    assert list(prior["dofs"]) == dofs and int(prior["n_postures"]) == len(X)
    np.testing.assert_allclose(prior["mean"], X.mean(axis=0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(prior["covariance"], np.cov(X.T), rtol=1e-10, atol=1e-15)
    gt = np.load(tmp_path / "gt.npz")
    vh, vrows = _csv(tmp_path / "out" / "validation_postures.csv")
    gh, grows = _csv(tmp_path / "out" / "glove_static.csv")
    assert list(gt["ids"]) == [r[0] for r in vrows] == [r[0] for r in grows]
    np.testing.assert_allclose(gt["X"], np.radians(np.array([r[3:18] for r in vrows], float)).T,
                               rtol=0, atol=1e-12)  # 15 x N in the file
    np.testing.assert_allclose(gt["Y"], np.array([r[1:] for r in grows], float).T, rtol=0,
                               atol=1e-12)


def _check_glove_and_estimates(tmp_path):
    gt = np.load(tmp_path / "gt.npz")
    hh, hrows = _csv(tmp_path / "H.csv")
    H = np.array([r[1:16] for r in hrows], float)
    offset = np.array([r[16] for r in hrows], float)
    # eq. 17 with an offset is the least-squares fit of Y on [X; 1]
    sol = np.linalg.lstsq(np.vstack([gt["X"], np.ones(gt["X"].shape[1])]).T, gt["Y"].T,
                          rcond=None)[0]
    np.testing.assert_allclose(H, sol[:15].T, rtol=0, atol=1e-9)
    np.testing.assert_allclose(offset, sol[15], rtol=0, atol=1e-9)
    dofs = list(gt["dofs"])
    truth = np.degrees(gt["X"].T)
    eh, erows = _csv(tmp_path / "eval" / "pose_errors.csv")
    mean_err = {}
    for method in ("mve", "pinv"):
        h, rows = _csv(tmp_path / f"est_{method}.csv")
        assert [r[0] for r in rows] == list(gt["ids"])
        est = np.array([[float(r[h.index(d)]) for d in dofs] for r in rows])
        per_pose = np.abs(est - truth).mean(axis=1)  # mean absolute joint-angle error [deg]
        np.testing.assert_allclose([float(r[eh.index(method)]) for r in erows], per_pose,
                                   rtol=1e-9)
        mean_err[method] = per_pose.mean()
    assert mean_err["mve"] < mean_err["pinv"]  # the paper's ordering
    assert (tmp_path / "eval" / "report.md").is_file()


def _check_design_glove(tmp_path):
    """design-glove: one-hot H of the brute-force trace(P_p) optimum, and its JSON."""
    import itertools

    prior = np.load(tmp_path / "prior.npz")
    P, dofs = prior["covariance"], list(prior["dofs"])
    header, rows = _csv(tmp_path / "H_design.csv")
    assert header == ["sensor", *dofs] and "# units: rad" in (tmp_path / "H_design.csv").read_text()
    H = np.array([r[1:] for r in rows], float)
    sensors = [r[0] for r in rows]
    assert H.shape == (5, 15) and np.array_equal(H.sum(axis=1), np.ones(5))
    assert set(np.unique(H)) == {0.0, 1.0}
    assert [dofs[j] for j in np.argmax(H, axis=1)] == sensors  # each row reads its DoF

    def trace(S):  # noise-free MVE posterior (eq. 16), by an explicit inverse
        S = list(S)
        return float(np.trace(P - P[:, S] @ np.linalg.inv(P[np.ix_(S, S)]) @ P[S, :]))

    scores = {S: trace(S) for S in itertools.combinations(range(15), 5)}
    best = min(scores.values())
    chosen = tuple(sorted(dofs.index(d) for d in sensors))
    np.testing.assert_allclose(scores[chosen], best, rtol=1e-9)
    info = json.loads((tmp_path / "H_design.json").read_text())
    assert info["sensors"] == sensors and info["criterion"] == "trace"
    assert info["noise_deg"] == 0.0 and info["subsets_evaluated"] == len(scores) == 3003
    np.testing.assert_allclose(info["value"], best, rtol=1e-9)  # [rad^2]
    np.testing.assert_allclose(info["trace_deg2"], np.rad2deg(np.rad2deg(best)), rtol=1e-9)
    np.testing.assert_allclose(info["expected_rmse_deg"], np.rad2deg(np.sqrt(best / 15)),
                               rtol=1e-9)
    sd = info["expected_sd_deg"]
    assert sorted(sd) == sorted(dofs)
    assert all(sd[d] < 1e-3 for d in sensors)  # noise-free: a measured DoF is known
    assert all(0 < sd[d] < 90 for d in dofs if d not in sensors)
    h_s = tuple(sorted(dofs.index(d) for d in info["paper_H_s"]["sensors"]))
    np.testing.assert_allclose(info["paper_H_s"]["value"], scores[h_s], rtol=1e-9)
    assert info["paper_H_s"]["value"] >= info["value"]


def _check_convert_with_prior(tmp_path, truth):
    """convert --prior on a validation trial: prior_filled counts, sd columns, accuracy."""
    header, rows = _csv(tmp_path / "v001.csv")
    text = (tmp_path / "v001.csv").read_text()
    dofs = header[1:16]
    assert '"prior_filled": "count"' in text and '"sd_IM": "deg"' in text
    assert [f"sd_{d}" for d in dofs] == [h for h in header if h.startswith("sd_")]
    col = {h: np.array([float(r[i]) if r[i] else np.nan for r in rows])
           for i, h in enumerate(header) if h in dofs or h.startswith("sd_")}
    filled = [r[header.index("prior_filled")] for r in rows]
    assert all(v.isdigit() for v in filled)  # an integer count per frame
    filled_n = np.array(filled, int)
    assert filled_n.min() >= 0 and filled_n.max() <= 15
    summary = json.loads((tmp_path / "v001.summary.json").read_text())
    assert summary["posterior"]["prior_filled_dof_frames"] == int(filled_n.sum())
    assert summary["posterior"]["prior_filled_frames"] == int((filled_n > 0).sum())
    # with the prior nothing is left empty (the palm is registered in every frame)
    est = np.column_stack([col[d] for d in dofs])
    assert np.isfinite(est).all()
    sd = np.column_stack([col[f"sd_{d}"] for d in dofs])  # [deg]
    assert np.isfinite(sd).all() and (sd > 0).all() and np.median(sd) < 5
    noise = summary["posterior"]["marker_noise_mm"]
    assert 0.25 < noise < 0.75  # the sample's 0.5 mm marker noise, from the residuals
    th, trows = _csv(truth / "S2_v001.csv")
    true = np.array(trows, float)[:, [th.index(d) for d in dofs]]
    err = est - true  # [deg]
    assert np.sqrt(np.mean(err**2)) < 1.5 and np.all(np.sqrt(np.mean(err**2, axis=0)) < 2.5)


def _holm(p):
    """Holm step-down adjusted p-values, by the definition (independent of statistics.holm)."""
    m = len(p)
    order = sorted(range(m), key=lambda i: p[i])
    rank = {i: k for k, i in enumerate(order)}
    return [max(min(1.0, (m - k) * p[order[k]]) for k in range(rank[i] + 1)) for i in range(m)]


def _check_paired_evaluation(tmp_path):
    """evaluate --paired --correction holm: paired tests, Holm p-values, bootstrap CIs."""
    from scipy import stats

    out = tmp_path / "eval_paired"
    eh, erows = _csv(out / "pose_errors.csv")
    assert eh == ["id", "mve", "pinv"]
    assert erows == _csv(tmp_path / "eval" / "pose_errors.csv")[1]  # the same errors
    e = {m: np.array([float(r[eh.index(m)]) for r in erows]) for m in ("mve", "pinv")}
    th, (trow,) = _csv(out / "pose_tests.csv")
    t = dict(zip(th, trow, strict=True))
    assert (t["method_a"], t["method_b"]) == ("mve", "pinv")
    assert t["test"] in ("T_paired", "W")
    ref = stats.ttest_rel(e["mve"], e["pinv"]) if t["test"] == "T_paired" else stats.wilcoxon(
        e["mve"], e["pinv"])
    np.testing.assert_allclose(float(t["statistic"]), ref.statistic, rtol=1e-9)
    np.testing.assert_allclose(float(t["p"]), ref.pvalue, rtol=1e-9)
    assert t["significant"] == str(ref.pvalue < 0.05)
    dh, drows = _csv(out / "dof_tests.csv")
    assert [r[0] for r in drows] == list(np.load(tmp_path / "gt.npz")["dofs"])
    p = [float(r[dh.index("p")]) for r in drows]
    adj = [float(r[dh.index("p_adjusted")]) for r in drows]
    assert all(0 <= v <= 1 for v in p) and all(a >= v for a, v in zip(adj, p, strict=True))
    np.testing.assert_allclose(adj, _holm(p), rtol=1e-12)
    assert [r[dh.index("significant")] for r in drows] == [str(a < 0.05) for a in adj]
    assert {r[dh.index("test")] for r in drows} <= {"T_paired", "W"}
    bh, brows = _csv(out / "bootstrap_ci.csv")
    assert bh == ["quantity", "estimate_deg", "ci_low_deg", "ci_high_deg", "level", "n_boot",
                  "seed"]
    b = {r[0]: [float(v) for v in r[1:]] for r in brows}
    want = {"mean mve": e["mve"].mean(), "mean pinv": e["pinv"].mean(),
            "mve - pinv": (e["mve"] - e["pinv"]).mean()}
    assert sorted(b) == sorted(want)
    for q, est in want.items():
        val, lo, hi, level, n_boot, _seed = b[q]
        np.testing.assert_allclose(val, est, rtol=1e-12)
        assert lo < val < hi and level == 0.95 and n_boot == 10000
    assert b["mve - pinv"][2] < 0  # MVE's paired advantage excludes zero
