"""Reconstruction errors and the paper's statistical comparisons (sections 4-5).

Inputs are joint angles in radians; every table this module returns is in
**degrees** (columns end in ``_deg`` / ``_deg2``).

Errors
------
* pose error ``e_i = (1/n) sum_j |x_ij - x_hat_ij|`` (mean absolute error over DoFs);
* per DoF: mean, sample sd (``ddof = 1``) and max of ``|x_ij - x_hat_ij|`` over poses;
* ``MSE = (1/N) sum_i ||x_i - x_hat_i||^2``.

Comparison procedure (:func:`compare`)
--------------------------------------
Lilliefors' test of normality on each sample and Levene's test of equal variances
(classic, mean-centred) at level ``alpha`` choose the test:

* both normal, equal variances -> two-tailed Student t-test (``T_eq``, symbol ◊);
* both normal, unequal variances -> Welch's t-test with Satterthwaite degrees of
  freedom (``T_neq``, symbol ‡);
* otherwise -> two-sided Mann-Whitney U test (``U``, no symbol).

As in the paper the two error samples are treated as independent.  p-values below
``p_floor`` are reported as 0; identical samples (e.g. a measured DoF with
noise-free readings: both errors 0) are not tested and reported as ``–``.

Paired procedure (:func:`compare_paired`, ``evaluate --paired``; not in the paper)
----------------------------------------------------------------------------------
Both methods estimate the *same* postures, so their errors are pairs.  The
differences ``d_i = e_a,i - e_b,i`` are tested for normality (Lilliefors); if they
pass, a paired t-test (``T_paired``, symbol †), else the Wilcoxon signed-rank test
(``W``, symbol §; zero differences dropped, Pratt's method not used).  Across DoFs
the p-values of one comparison can be adjusted by Holm's step-down method
(:func:`holm`; ``--correction holm``), which controls the family-wise error rate;
``significant`` then uses the adjusted p.  :func:`bootstrap_ci` gives percentile
bootstrap confidence intervals (poses resampled with replacement, seeded) of each
method's mean pose error and of the paired difference of means.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from mocap2joints.config import EvaluationConfig
from mocap2joints.conventions import default_dofs
from mocap2joints.errors import DimensionError

__all__ = ["pose_errors", "dof_errors", "mse", "Comparison", "compare", "compare_paired",
           "holm", "bootstrap_ci", "Evaluation", "evaluate_methods", "TEST_SYMBOLS"]

log = logging.getLogger(__name__)

#: Table symbols of the paper: ◊ T_eq, ‡ T_neq, none for U.
TEST_SYMBOLS = {"T_eq": "◊", "T_neq": "‡", "U": "", "none": "",
                "T_paired": "†", "W": "§"}
#: ``--correction`` choices for the p-values across DoFs.
CORRECTIONS = ("none", "holm")
NO_TEST = "–"


def _pair(X_true, X_hat) -> tuple[np.ndarray, np.ndarray]:
    A = np.atleast_2d(np.asarray(X_true, float))
    B = np.atleast_2d(np.asarray(X_hat, float))
    if A.shape != B.shape:
        raise DimensionError(f"true postures {A.shape} and estimates {B.shape} differ in shape")
    return A, B


def pose_errors(X_true, X_hat, /) -> np.ndarray:
    """Per-pose mean absolute error over DoFs.

    Parameters
    ----------
    X_true, X_hat : array_like, shape (N, n)
        True and estimated postures (rows) [any angle unit].

    Returns
    -------
    ndarray, shape (N,)
        ``mean_j |X_true - X_hat|`` in the input unit.
    """
    A, B = _pair(X_true, X_hat)
    return np.mean(np.abs(A - B), axis=1)


def dof_errors(X_true, X_hat, /) -> dict[str, np.ndarray]:
    """Per-DoF mean, sample sd (``ddof=1``) and max of absolute errors over poses.

    Returns
    -------
    dict with ``"mean"``, ``"sd"``, ``"max"``: ndarray, shape (n,)
        In the input unit.
    """
    A, B = _pair(X_true, X_hat)
    E = np.abs(A - B)
    sd = E.std(axis=0, ddof=1) if E.shape[0] > 1 else np.full(E.shape[1], np.nan)
    return {"mean": E.mean(axis=0), "sd": sd, "max": E.max(axis=0)}


def mse(X_true, X_hat, /) -> float:
    """Mean over poses of the squared error norm ``||x - x_hat||^2`` [input unit^2]."""
    A, B = _pair(X_true, X_hat)
    return float(np.mean(np.sum((A - B) ** 2, axis=1)))


@dataclass(frozen=True)
class Comparison:
    """Outcome of :func:`compare`.

    Attributes
    ----------
    test : {"T_eq", "T_neq", "U", "none"}
        ``"none"``: identical samples, no test.
    statistic : float
        t or U statistic (NaN for ``"none"``).
    p : float
        Two-sided p-value (NaN for ``"none"``).
    p_reported : float
        ``0`` when ``p < p_floor``, else ``p``.
    normality_p : tuple of float
        Lilliefors p-values of the two samples (NaN for a constant sample).
    levene_p : float
        Levene p-value (NaN when not computed).
    significant : bool or None
        ``p < alpha``; ``None`` for ``"none"``.
    """

    test: str
    statistic: float
    p: float
    p_reported: float
    normality_p: tuple[float, float]
    levene_p: float
    significant: bool | None

    @property
    def symbol(self) -> str:
        """The paper's table symbol of the test."""
        return TEST_SYMBOLS[self.test]

    @property
    def p_text(self) -> str:
        """The p-value as in the paper's tables: ``–``, ``0`` or 4 decimals, then the symbol."""
        if self.test == "none":
            return NO_TEST
        txt = "0" if self.p_reported == 0 else f"{self.p_reported:.4f}"
        return f"{txt} {self.symbol}".strip()


def _lilliefors_p(x: np.ndarray) -> float:
    from statsmodels.stats.diagnostic import lilliefors

    if np.ptp(x) == 0:
        return float("nan")  # a constant sample is not normal; the test is undefined
    return float(lilliefors(x, dist="norm", pvalmethod="table")[1])


def compare(errors_a, errors_b, /, *, alpha: float = 0.05, p_floor: float = 1e-4,
            levene_center: str = "mean", identical_atol: float = 1e-9) -> Comparison:
    """Compare two error samples with the paper's test selection (module docstring).

    Parameters
    ----------
    errors_a, errors_b : array_like, shape (N_a,), (N_b,)
        Error samples (finite), at least 4 values each.
    alpha : float
        Level of the normality, variance and comparison tests.
    p_floor : float
        p-values below this are reported as 0 (paper: 1e-4).
    levene_center : {"mean", "median"}
        Centre of Levene's test (``"median"``: Brown-Forsythe).
    identical_atol : float
        Samples of equal length whose values differ by at most this (in the unit
        of the errors; rounding level) are identical: no test, ``p_text`` ``–``.

    Returns
    -------
    Comparison

    Raises
    ------
    DimensionError
        Fewer than 4 values or non-finite values.
    """
    a = np.asarray(errors_a, float).ravel()
    b = np.asarray(errors_b, float).ravel()
    for name, x in (("errors_a", a), ("errors_b", b)):
        if x.size < 4:
            raise DimensionError(f"{name} has {x.size} values; the tests need at least 4")
        if not np.all(np.isfinite(x)):
            raise DimensionError(f"{name} contains NaN/inf; drop failed estimates first")
    nan = float("nan")
    if a.shape == b.shape and np.allclose(a, b, rtol=0.0, atol=identical_atol):
        return Comparison("none", nan, nan, nan, (nan, nan), nan, None)
    pa, pb = _lilliefors_p(a), _lilliefors_p(b)
    normal = bool(pa >= alpha and pb >= alpha)  # NaN (constant sample) -> not normal
    lev = nan
    if normal:
        lev = float(stats.levene(a, b, center=levene_center).pvalue)
        test = "T_eq" if lev >= alpha else "T_neq"
        res = stats.ttest_ind(a, b, equal_var=(test == "T_eq"))
    else:
        test = "U"
        res = stats.mannwhitneyu(a, b, alternative="two-sided")
    p = float(res.pvalue)
    return Comparison(test, float(res.statistic), p, 0.0 if p < p_floor else p, (pa, pb),
                      lev, bool(p < alpha))


def compare_paired(errors_a, errors_b, /, *, alpha: float = 0.05, p_floor: float = 1e-4,
                   identical_atol: float = 1e-9) -> Comparison:
    """Compare paired error samples: paired t-test or Wilcoxon signed-rank (module docstring).

    Parameters
    ----------
    errors_a, errors_b : array_like, shape (N,)
        Errors of two methods on the same N postures, in the same order (finite, N >= 4).
    alpha : float
        Level of the normality test of the differences and of the comparison.
    p_floor : float
        p-values below this are reported as 0.
    identical_atol : float
        Differences all within this: identical, no test.

    Returns
    -------
    Comparison
        ``normality_p = (p of the differences, NaN)``, ``levene_p`` NaN.

    Raises
    ------
    DimensionError
        Unequal lengths, fewer than 4 pairs or non-finite values.
    """
    a = np.asarray(errors_a, float).ravel()
    b = np.asarray(errors_b, float).ravel()
    if a.shape != b.shape:
        raise DimensionError(f"paired samples have {a.size} and {b.size} values; pair the "
                             "same postures")
    if a.size < 4:
        raise DimensionError(f"{a.size} pairs; the tests need at least 4")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise DimensionError("errors contain NaN/inf; drop failed estimates first")
    nan = float("nan")
    d = a - b
    if np.all(np.abs(d) <= identical_atol):
        return Comparison("none", nan, nan, nan, (nan, nan), nan, None)
    pn = _lilliefors_p(d)
    if pn >= alpha:  # NaN (constant difference) -> not normal -> Wilcoxon
        test = "T_paired"
        res = stats.ttest_rel(a, b)
    else:
        test = "W"
        res = stats.wilcoxon(a, b, zero_method="wilcox", alternative="two-sided")
    p = float(res.pvalue)
    return Comparison(test, float(res.statistic), p, 0.0 if p < p_floor else p, (pn, nan),
                      nan, bool(p < alpha))


def holm(pvalues, /) -> np.ndarray:
    """Holm's step-down adjusted p-values (NaN entries are ignored and stay NaN).

    For the m finite p-values sorted ascending ``p_(1) <= ... <= p_(m)``:
    ``p~_(k) = max_{j <= k} min(1, (m - j + 1) p_(j))``.

    Parameters
    ----------
    pvalues : array_like, shape (K,)

    Returns
    -------
    ndarray, shape (K,)
    """
    p = np.asarray(pvalues, float).ravel()
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = ok.size
    if m == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    adj = np.minimum(1.0, (m - np.arange(m)) * p[order])
    out[order] = np.maximum.accumulate(adj)
    return out


def bootstrap_ci(samples: Mapping[str, np.ndarray], /, *, reference: str,
                 n_boot: int = 10_000, level: float = 0.95, seed: int = 0) -> pd.DataFrame:
    """Percentile bootstrap CIs of mean pose errors and of paired differences of means.

    Poses are resampled with replacement (the same resample for every method, so
    the differences keep their pairing).

    Parameters
    ----------
    samples : mapping name -> array_like, shape (N,)
        Pose errors of each method on the same poses [deg].
    reference : str
        Differences are ``reference - other``.
    n_boot : int
        Bootstrap resamples.
    level : float
        Confidence level.
    seed : int
        Seed of the resampling.

    Returns
    -------
    DataFrame
        Columns ``quantity`` (``mean <m>`` or ``<ref> - <m>``), ``estimate_deg``,
        ``ci_low_deg``, ``ci_high_deg``, ``level``, ``n_boot``, ``seed``.
    """
    if not 0 < level < 1:
        raise DimensionError(f"confidence level must be in (0, 1), got {level}")
    E = {k: np.asarray(v, float).ravel() for k, v in samples.items()}
    N = len(next(iter(E.values())))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, N, size=(int(n_boot), N))
    lo, hi = 100 * (1 - level) / 2, 100 * (1 + level) / 2
    rows = []

    def row(name, x):
        boots = x[idx].mean(axis=1)
        rows.append({"quantity": name, "estimate_deg": float(x.mean()),
                     "ci_low_deg": float(np.percentile(boots, lo)),
                     "ci_high_deg": float(np.percentile(boots, hi)), "level": level,
                     "n_boot": int(n_boot), "seed": seed})

    for m, x in E.items():
        row(f"mean {m}", x)
    for m, x in E.items():
        if m != reference:
            row(f"{reference} - {m}", E[reference] - x)
    return pd.DataFrame(rows)


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Tidy result tables of :func:`evaluate_methods` (all angles in degrees).

    Attributes
    ----------
    per_dof : DataFrame
        One row per (DoF, method): ``dof, measured, method, mean_deg, sd_deg,
        max_deg``.
    dof_tests : DataFrame
        One row per (DoF, comparison): ``dof, measured, method_a, method_b, test,
        symbol, statistic, p, p_reported, p_text, significant``.
    summary : DataFrame
        One row per method: ``method, mean_deg, sd_deg, max_deg, mse_deg2, n_poses``
        (pose errors ``e_i``).
    pose_tests : DataFrame
        Comparisons of the pose errors, columns as ``dof_tests`` without the DoF.
    pose_errors : DataFrame
        Index ``id``, one column per method: ``e_i`` [deg].
    methods, dofs, measured : tuple of str
    reference : str
        Method every other method is compared with.
    n_excluded : int
        Poses dropped because the truth or an estimate had NaN.
    meta : dict
        Units, alpha, the test procedure, ``paired`` and ``correction``.
    bootstrap : DataFrame
        With ``paired=True``: :func:`bootstrap_ci` of the pose errors; else empty.
    """

    per_dof: pd.DataFrame
    dof_tests: pd.DataFrame
    summary: pd.DataFrame
    pose_tests: pd.DataFrame
    pose_errors: pd.DataFrame
    methods: tuple[str, ...]
    dofs: tuple[str, ...]
    measured: tuple[str, ...]
    reference: str
    n_excluded: int = 0
    meta: dict = field(default_factory=dict)
    bootstrap: pd.DataFrame = field(default_factory=pd.DataFrame)

    def paper_table(self) -> pd.DataFrame:
        """Wide table shaped like the paper's Tables 1-3 (strings, degrees).

        Rows: DoFs (measured ones starred).  Columns: ``"<method> mean±sd"`` per
        method, ``"<method> max"`` per method, ``"p (<ref> vs <other>)"`` per
        comparison.
        """
        rows = []
        for dof in self.dofs:
            label = f"{dof}*" if dof in self.measured else dof
            row: dict[str, str] = {"DoF": label}
            sub = self.per_dof[self.per_dof.dof == dof].set_index("method")
            for m in self.methods:
                row[f"{m} mean±sd"] = format_mean_sd(sub.at[m, "mean_deg"], sub.at[m, "sd_deg"])
            for m in self.methods:
                row[f"{m} max"] = f"{sub.at[m, 'max_deg']:.2f}"
            for t in self.dof_tests[self.dof_tests.dof == dof].itertuples():
                row[f"p ({t.method_a} vs {t.method_b})"] = t.p_text
            rows.append(row)
        return pd.DataFrame(rows)


def _test_row(c: Comparison) -> dict:
    return {"test": c.test, "symbol": c.symbol, "statistic": c.statistic, "p": c.p,
            "p_reported": c.p_reported, "p_text": c.p_text, "significant": c.significant}


def evaluate_methods(X_true, estimates: Mapping[str, np.ndarray], /, *, dofs: Sequence[str] | None = None,
                     measured: Sequence[str] = (), reference: str | None = None,
                     ids: Sequence | np.ndarray | None = None, config: EvaluationConfig | None = None,
                     paired: bool = False, correction: str = "none", n_boot: int = 10_000,
                     level: float = 0.95) -> Evaluation:
    """Errors of several estimators against the truth, with the paper's tests.

    Parameters
    ----------
    X_true : array_like, shape (N, n)
        True postures as rows [rad].
    estimates : mapping name -> array_like, shape (N, n)
        Estimated postures [rad], rows matching ``X_true``.
    dofs : sequence of str, optional
        Column names (length n); default: the canonical hand.
    measured : sequence of str
        DoFs read by the glove (starred in the tables).
    reference : str, optional
        Method compared with every other one (default ``"mve"`` if present, else the
        first).
    ids : sequence or ndarray, shape (N,), optional
        Pose identifiers (index of ``pose_errors``).
    config : EvaluationConfig, optional
        ``alpha``, ``p_floor`` and ``seed`` (of the bootstrap).
    paired : bool
        ``False`` (default): the paper's procedure (:func:`compare`); ``True``: the
        paired tests (:func:`compare_paired`) and bootstrap CIs.
    correction : {"none", "holm"}
        Adjustment of the per-DoF p-values of each comparison across DoFs (adds a
        ``p_adjusted`` column to ``dof_tests``; ``significant`` then uses it).
    n_boot, level : int, float
        Bootstrap resamples and confidence level (``paired=True``).

    Returns
    -------
    Evaluation

    Raises
    ------
    DimensionError
        Shape or name mismatches, unknown measured DoFs, fewer than 4 usable poses.
    """
    cfg = config or EvaluationConfig()
    if correction not in CORRECTIONS:
        raise DimensionError(f"correction {correction!r}: use one of {', '.join(CORRECTIONS)}")
    test_fn = compare_paired if paired else compare
    dofs = default_dofs(dofs)
    X, est, ref, ids_arr = _checked_inputs(X_true, estimates, dofs, measured, reference, ids)
    methods = tuple(est)
    ok = _usable_poses(X, est)
    Xd, Ed = np.rad2deg(X[ok]), {m: np.rad2deg(E[ok]) for m, E in est.items()}
    abs_err = {m: np.abs(Xd - E) for m, E in Ed.items()}
    others = [m for m in methods if m != ref]
    tests = {"alpha": cfg.alpha, "p_floor": cfg.p_floor}
    per_dof, dt = _dof_tables(abs_err, dofs, measured, ref, others, test_fn, tests,
                              holm_adjusted=correction == "holm")
    pose = {m: abs_err[m].mean(axis=1) for m in methods}
    summary, pose_tests = _pose_rows(pose, Xd, Ed, ref, others, test_fn, tests)
    boot = bootstrap_ci(pose, reference=ref, n_boot=n_boot, level=level, seed=cfg.seed) \
        if paired else pd.DataFrame()
    return Evaluation(
        per_dof=per_dof, dof_tests=dt, summary=summary, pose_tests=pose_tests,
        pose_errors=pd.DataFrame(pose, index=pd.Index(ids_arr[ok], name="id")),
        methods=methods, dofs=dofs, measured=tuple(measured), reference=ref,
        n_excluded=int(np.sum(~ok)), bootstrap=boot,
        meta={"units": "deg", "alpha": cfg.alpha, "p_floor": cfg.p_floor,
              "sd": "sample sd (ddof=1)", "tests": _PROCEDURES[paired], "paired": paired,
              "correction": correction})


_PROCEDURES = {True: "paired: Lilliefors on the differences -> paired t (T_paired) / Wilcoxon "
                     "signed-rank (W)",
               False: "Lilliefors + Levene(mean) -> T_eq / T_neq / U"}


def _dof_tables(abs_err: Mapping[str, np.ndarray], dofs: Sequence[str], measured: Sequence[str],
                ref: str, others: Sequence[str], test_fn, tests: Mapping[str, float], *,
                holm_adjusted: bool) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The per-DoF error table and the per-DoF tests (Holm-adjusted if asked) [deg]."""
    per_dof, dof_tests = _per_dof_rows(abs_err, dofs, measured, ref, others, test_fn, tests)
    dt = pd.DataFrame(dof_tests, columns=["dof", "measured", "method_a", "method_b",
                                          *_TEST_COLUMNS])
    if holm_adjusted:
        _holm_adjust(dt, others, alpha=tests["alpha"], p_floor=tests["p_floor"])
    return pd.DataFrame(per_dof), dt


def _pose_rows(pose: Mapping[str, np.ndarray], Xd: np.ndarray, Ed: Mapping[str, np.ndarray],
               ref: str, others: Sequence[str], test_fn,
               tests: Mapping[str, float]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The per-method summary of the pose errors [deg] and the reference-vs-other tests."""
    summary = [{"method": m, "mean_deg": e.mean(), "sd_deg": e.std(ddof=1), "max_deg": e.max(),
                "mse_deg2": mse(Xd, Ed[m]), "n_poses": len(Xd)} for m, e in pose.items()]
    rows = [{"method_a": ref, "method_b": o, **_test_row(test_fn(pose[ref], pose[o], **tests))}
            for o in others]
    return (pd.DataFrame(summary),
            pd.DataFrame(rows, columns=["method_a", "method_b", *_TEST_COLUMNS]))


#: Columns of a test result row (:func:`_test_row`) in the test tables.
_TEST_COLUMNS = ("test", "symbol", "statistic", "p", "p_reported", "p_text", "significant")


def _checked_inputs(X_true, estimates: Mapping[str, np.ndarray], dofs: tuple[str, ...],
                    measured: Sequence[str], reference: str | None, ids):
    """Validate :func:`evaluate_methods`' inputs: truth, estimates, reference and ids."""
    X = np.atleast_2d(np.asarray(X_true, float))
    if X.ndim != 2 or X.shape[1] != len(dofs):
        raise DimensionError(f"X_true has shape {X.shape}, expected (N, {len(dofs)})")
    if not estimates:
        raise DimensionError("no estimates to evaluate")
    methods = tuple(estimates)
    est = {}
    for name in methods:
        E = np.atleast_2d(np.asarray(estimates[name], float))
        if E.shape != X.shape:
            raise DimensionError(f"estimate {name!r} has shape {E.shape}, truth {X.shape}")
        est[name] = E
    bad = [d for d in measured if d not in dofs]
    if bad:
        raise DimensionError(f"measured DoFs {', '.join(bad)} unknown (valid: {' '.join(dofs)})")
    ref = reference or ("mve" if "mve" in methods else methods[0])
    if ref not in methods:
        raise DimensionError(f"reference method {ref!r} not among {', '.join(methods)}")
    ids_arr = np.arange(X.shape[0]) if ids is None else np.asarray(ids)
    if ids_arr.shape != (X.shape[0],):
        raise DimensionError(f"{ids_arr.size} ids for {X.shape[0]} poses")
    return X, est, ref, ids_arr


def _usable_poses(X: np.ndarray, est: Mapping[str, np.ndarray]) -> np.ndarray:
    """Poses finite in the truth and every estimate (the others are logged as excluded)."""
    ok = np.isfinite(X).all(axis=1)
    for E in est.values():
        ok &= np.isfinite(E).all(axis=1)
    n_excl = int(np.sum(~ok))
    if n_excl:
        log.warning("evaluation: %d poses with NaN in the truth or an estimate are excluded",
                    n_excl)
    if ok.sum() < 4:
        raise DimensionError(f"only {int(ok.sum())} usable poses; the tests need at least 4")
    return ok


def _per_dof_rows(abs_err: Mapping[str, np.ndarray], dofs: Sequence[str],
                  measured: Sequence[str], ref: str, others: Sequence[str], test_fn,
                  tests: Mapping[str, float]) -> tuple[list[dict], list[dict]]:
    """Per-DoF error statistics of each method, and ``ref`` tested against the others."""
    per_dof, dof_tests = [], []
    for j, dof in enumerate(dofs):
        meas = dof in measured
        for m in abs_err:
            e = abs_err[m][:, j]
            per_dof.append({"dof": dof, "measured": meas, "method": m, "mean_deg": e.mean(),
                            "sd_deg": e.std(ddof=1), "max_deg": e.max()})
        for o in others:
            c = test_fn(abs_err[ref][:, j], abs_err[o][:, j], **tests)
            dof_tests.append({"dof": dof, "measured": meas, "method_a": ref, "method_b": o,
                              **_test_row(c)})
    return per_dof, dof_tests


def _holm_adjust(dt: pd.DataFrame, others: Sequence[str], *, alpha: float,
                 p_floor: float) -> None:
    """Holm-adjust the per-DoF p-values of each comparison in place (``p_adjusted``)."""
    dt["p_adjusted"] = np.nan
    for o in others:
        rows = (dt.method_b == o).to_numpy()
        adj = holm(dt.loc[rows, "p"].to_numpy(float))
        dt.loc[rows, "p_adjusted"] = adj
        tested = np.isfinite(adj)
        sig = [bool(v < alpha) if t else None for v, t in zip(adj, tested, strict=True)]
        dt.loc[rows, "significant"] = pd.Series(sig, index=dt.index[rows], dtype=object)
        rep = np.where(adj < p_floor, 0.0, adj)
        dt.loc[rows, "p_reported"] = np.where(tested, rep, np.nan)
        dt.loc[rows, "p_text"] = [
            t if not ok_ else f"{'0' if r == 0 else f'{r:.4f}'} {TEST_SYMBOLS[k]}".strip()
            for t, ok_, r, k in zip(dt.loc[rows, "p_text"], tested, rep,
                                    dt.loc[rows, "test"], strict=True)]


def format_mean_sd(mean: float, sd: float) -> str:
    """``"12.12±9.98"`` (2 decimals)."""
    if math.isnan(sd):
        return f"{mean:.2f}"
    return f"{mean:.2f}±{sd:.2f}"
