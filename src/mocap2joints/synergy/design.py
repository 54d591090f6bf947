"""Designing a glove: which K joints a selection glove should measure.

For a selection ``H`` (one-hot rows, gain 1) reading the DoFs ``S`` with white noise
``R = r I`` (``r = (D pi/180)^2`` rad^2 for a sensor sd of ``D`` degrees), the MVE
posterior covariance (paper eqs. 13-15; eq. 16 for ``r = 0``) is

    ``P_p(S) = P_o - P_o[:, S] (P_o[S, S] + r I)^-1 P_o[S, :]``,

independent of the readings.  Two criteria are minimised over the subsets ``S`` of
size K of the candidate DoFs:

* ``trace``: ``tr P_p(S)`` [rad^2], the expected squared error norm of MVE
  (its Monte Carlo MSE);
* ``logdet``: ``log det P_p(S) = log det P_o + K log r - log det(P_o[S, S] + r I)``
  (matrix determinant lemma), the log-volume of the posterior; it needs ``r > 0``
  (without noise the measured DoFs have zero posterior variance, ``-inf``).

Search: every subset when there are at most ``max_subsets`` of them (default 1e5;
``C(15, 5) = 3003``), evaluated in batches; otherwise greedy forward selection
followed by swap refinement (exchange one chosen DoF for one unchosen while the
criterion decreases), repeated from a few seeded random starts; the best local
optimum found is returned (not guaranteed global).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mocap2joints.errors import ConfigError, DimensionError
from mocap2joints.gaussian import condition_on, whiten

__all__ = ["GloveDesign", "design_glove", "selection_criterion", "CRITERIA",
           "MAX_EXHAUSTIVE_SUBSETS"]

CRITERIA = ("trace", "logdet")
#: Exhaustive search up to this many subsets, greedy + swaps beyond.
MAX_EXHAUSTIVE_SUBSETS = 100_000
_BATCH = 4096


@dataclass(frozen=True, eq=False)
class GloveDesign:
    """The chosen selection glove and how it ranks.

    Attributes
    ----------
    sensors : tuple of str
        Chosen DoFs, in the prior's DoF order.
    H : ndarray, shape (K, n)
        Selection matrix (one-hot rows, gain 1) [readings/rad, readings in rad].
    criterion : str
        ``"trace"`` or ``"logdet"``.
    noise_deg : float
        Sensor noise sd D [deg].
    value : float
        Criterion of the chosen subset (``trace``: rad^2; ``logdet``: log rad^2).
    posterior_sd : ndarray, shape (n,)
        Expected posterior sd of every DoF, ``sqrt(diag P_p)`` [rad].
    runners_up : list of (tuple of str, float)
        The best subsets found, best first (the chosen one first); exhaustive: the
        overall ranking; greedy: among the subsets evaluated.
    search : str
        ``"exhaustive"`` or ``"greedy+swap"``.
    n_evaluated : int
        Subsets whose criterion was computed.
    dofs : tuple of str
    candidates : tuple of str
    """

    sensors: tuple[str, ...]
    H: np.ndarray
    criterion: str
    noise_deg: float
    value: float
    posterior_sd: np.ndarray
    runners_up: list[tuple[tuple[str, ...], float]]
    search: str
    n_evaluated: int
    dofs: tuple[str, ...]
    candidates: tuple[str, ...] = field(default=())


def _batch_values(P: np.ndarray, subsets: np.ndarray, r: float, criterion: str) -> np.ndarray:
    """Criterion of each row of ``subsets`` (B, K) of DoF indices (vectorised)."""
    B, K = subsets.shape
    A = P[subsets[:, :, None], subsets[:, None, :]] + r * np.eye(K)  # (B, K, K)
    if criterion == "logdet":
        sign, ld = np.linalg.slogdet(A)
        _, ld0 = np.linalg.slogdet(P)
        out = ld0 + K * math.log(r) - ld
        return np.where(sign > 0, out, np.inf)
    # tr P_p = tr P_o - ||W||_F^2 with W = L^-1 P_o[S, :], A = L L^T (gaussian.whiten)
    try:
        _, W = whiten(A, P[subsets])  # (B, K, n)
    except np.linalg.LinAlgError:  # a block not positive definite: one by one
        if B == 1:  # readings of linearly dependent DoFs: not a usable glove
            return np.array([np.inf])
        return np.array([_batch_values(P, s[None], r, criterion)[0] for s in subsets])
    return np.trace(P) - np.einsum("bkn,bkn->b", W, W)


def selection_criterion(covariance, measured: Sequence[int], /, *, noise_var: float = 0.0,
                        criterion: str = "trace") -> float:
    """Criterion of the selection glove reading the DoF indices ``measured``.

    Parameters
    ----------
    covariance : array_like, shape (n, n)
        ``P_o`` [rad^2].
    measured : sequence of int
        Column indices of the measured DoFs.
    noise_var : float
        ``r`` [rad^2] (``R = r I``).
    criterion : {"trace", "logdet"}

    Returns
    -------
    float
        ``tr P_p`` [rad^2] or ``log det P_p``.
    """
    P = np.asarray(covariance, float)
    return float(_batch_values(P, np.asarray([list(measured)], dtype=np.intp), noise_var,
                               criterion)[0])


def _posterior_sd(P: np.ndarray, S: Sequence[int], r: float) -> np.ndarray:
    Pp = condition_on(P, list(S), noise_var=r).covariance
    return np.sqrt(np.clip(np.diag(Pp), 0.0, None))


def design_glove(prior, /, *, sensors: int, candidates: Sequence[str] | None = None,
                 noise_deg: float = 0.0, criterion: str = "trace",
                 max_subsets: int = MAX_EXHAUSTIVE_SUBSETS, top: int = 10,
                 restarts: int = 8) -> GloveDesign:
    """Choose ``sensors`` DoFs for a selection glove (module docstring).

    Parameters
    ----------
    prior : Prior
        ``dofs``, ``covariance`` [rad^2].
    sensors : int
        K, 1 <= K <= number of candidates.
    candidates : sequence of str, optional
        DoFs a sensor may be put on (default: all).
    noise_deg : float
        Sensor noise sd D [deg], >= 0 (0: the noise-free limit, eq. 16).
    criterion : {"trace", "logdet"}
        ``logdet`` needs ``noise_deg > 0``.
    max_subsets : int
        Exhaustive search up to this many subsets.
    top : int
        Runners-up kept.
    restarts : int
        Greedy search only: swap refinement is also run from this many random
        subsets (seeded, so the result is deterministic); the best local optimum wins.

    Returns
    -------
    GloveDesign

    Raises
    ------
    ConfigError
        Bad K, noise, criterion, or ``logdet`` without noise.
    DimensionError
        Unknown or duplicated candidate DoFs.
    """
    dofs = tuple(prior.dofs)
    P = np.asarray(prior.covariance, float)
    cand, K = _checked_design_args(dofs, sensors, candidates, noise_deg, criterion)
    ci = np.array(sorted(dofs.index(c) for c in cand), dtype=np.intp)
    r = math.radians(noise_deg) ** 2
    if math.comb(len(ci), K) <= max_subsets:
        search, seen = "exhaustive", _exhaustive(P, ci, K, r, criterion)
    else:
        search, seen = "greedy+swap", _greedy_swap(P, ci, K, r, criterion, restarts)
    ranked = sorted(seen.items(), key=lambda kv: (kv[1], kv[0]))
    if search == "greedy+swap":
        ranked = [kv for kv in ranked if len(kv[0]) == K]
    best_idx, best_val = ranked[0]
    names = tuple(dofs[i] for i in best_idx)
    H = np.zeros((K, len(dofs)))
    H[np.arange(K), list(best_idx)] = 1.0
    return GloveDesign(sensors=names, H=H, criterion=criterion, noise_deg=float(noise_deg),
                       value=float(best_val), posterior_sd=_posterior_sd(P, best_idx, r),
                       runners_up=[(tuple(dofs[i] for i in s), float(v))
                                   for s, v in ranked[:max(top, 1)]],
                       search=search, n_evaluated=len(seen), dofs=dofs,
                       candidates=tuple(dofs[i] for i in ci))


def _checked_design_args(dofs: tuple[str, ...], sensors, candidates: Sequence[str] | None,
                         noise_deg, criterion: str) -> tuple[tuple[str, ...], int]:
    """Validate :func:`design_glove`'s settings; the candidate DoFs and K."""
    if criterion not in CRITERIA:
        raise ConfigError(f"--criterion {criterion!r}: use one of {', '.join(CRITERIA)}")
    if not (isinstance(noise_deg, (int, float)) and math.isfinite(noise_deg)
            and noise_deg >= 0):
        raise ConfigError(f"--noise-deg {noise_deg!r}: must be a finite sd >= 0 [deg]")
    if criterion == "logdet" and noise_deg == 0:
        raise ConfigError("--criterion logdet needs --noise-deg D > 0: without noise the "
                          "measured DoFs have zero posterior variance (log det = -inf); "
                          "use --criterion trace or give the sensors' noise sd")
    cand = dofs if candidates is None else tuple(candidates)
    unknown = [c for c in cand if c not in dofs]
    if unknown:
        raise DimensionError(f"--candidates: unknown DoFs {', '.join(unknown)} (valid: "
                             f"{' '.join(dofs)})")
    if len(set(cand)) != len(cand):
        raise DimensionError("--candidates: a DoF is listed twice")
    if isinstance(sensors, bool) or not isinstance(sensors, (int, np.integer)) \
            or not 1 <= sensors <= len(cand):
        raise ConfigError(f"--sensors {sensors!r}: must be 1..{len(cand)} (the number of "
                          "candidate DoFs)")
    return cand, int(sensors)


def _exhaustive(P: np.ndarray, ci: np.ndarray, K: int, r: float, criterion: str
                ) -> dict[tuple[int, ...], float]:
    """Criterion of every K-subset of the candidate indices ``ci``, in batches."""
    seen: dict[tuple[int, ...], float] = {}
    it = itertools.combinations(ci.tolist(), K)
    while True:
        chunk = list(itertools.islice(it, _BATCH))
        if not chunk:
            return seen
        vals = _batch_values(P, np.asarray(chunk, dtype=np.intp), r, criterion)
        seen.update(zip(chunk, vals.tolist(), strict=True))


def _greedy_swap(P: np.ndarray, ci: np.ndarray, K: int, r: float, criterion: str,
                 restarts: int) -> dict[tuple[int, ...], float]:
    """Greedy forward selection, then swap refinement from it and ``restarts`` seeded starts.

    Returns every subset evaluated (of sizes 1..K) with its criterion.
    """
    seen: dict[tuple[int, ...], float] = {}

    def evaluate(subsets: list[tuple[int, ...]]) -> np.ndarray:
        new = [s for s in subsets if s not in seen]
        if new:
            v = _batch_values(P, np.asarray(new, dtype=np.intp), r, criterion)
            seen.update(zip(new, v.tolist(), strict=True))
        return np.array([seen[s] for s in subsets])

    def refine(chosen: tuple[int, ...]) -> tuple[int, ...]:
        """Best single exchange while it lowers the criterion (a swap-local optimum)."""
        evaluate([chosen])
        while True:
            swaps = [tuple(sorted({*chosen} - {a} | {int(b)}))
                     for a in chosen for b in ci if b not in chosen]
            v = evaluate(swaps)
            j = int(np.argmin(v))
            if not v[j] < seen[chosen] - 1e-15 * abs(seen[chosen]):
                return chosen
            chosen = swaps[j]

    chosen: tuple[int, ...] = ()
    for _ in range(K):  # greedy forward selection
        opts = [tuple(sorted((*chosen, int(c)))) for c in ci if c not in chosen]
        chosen = opts[int(np.argmin(evaluate(opts)))]
    refine(chosen)
    starts = np.random.default_rng(0)  # fixed seed: the design is deterministic
    for _ in range(restarts):
        refine(tuple(sorted(int(c) for c in starts.choice(ci, K, replace=False))))
    return seen
