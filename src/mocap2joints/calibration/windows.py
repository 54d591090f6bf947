"""The reference window: the stillest stretch of a static trial, gross outliers removed."""

from __future__ import annotations

import contextlib
import warnings

import numpy as np

__all__ = ["stillest_window", "reject_outliers", "mean_sd", "quiet", "OUTLIER_MADS",
           "OUTLIER_MIN_M"]


def stillest_window(pos: np.ndarray, n: int):
    """Start index of the stillest ``n``-sample window (n <= T) and marker sds (M,) there [m]."""
    valid = np.isfinite(pos[..., 0])
    with quiet():
        ref = np.nan_to_num(np.nanmean(pos, axis=0))  # (M, 3) keeps the sums small
    x = np.where(valid[..., None], pos - ref, 0.0)
    z = np.zeros((1,) + x.shape[1:])
    c0 = np.concatenate([np.zeros((1, pos.shape[1])), np.cumsum(valid, 0)])
    c1 = np.concatenate([z, np.cumsum(x, 0)])
    c2 = np.concatenate([z, np.cumsum(x * x, 0)])
    cnt = c0[n:] - c0[:-n]
    s1 = c1[n:] - c1[:-n]
    s2 = c2[n:] - c2[:-n]
    with np.errstate(invalid="ignore", divide="ignore"):
        var = (s2 / cnt[..., None] - (s1 / cnt[..., None]) ** 2).clip(min=0).sum(-1)
    sd = np.where(cnt >= 2, np.sqrt(var), np.nan)
    seen = valid.any(0)
    covered = (cnt[:, seen] >= max(2, n // 2)).all(1)
    with np.errstate(invalid="ignore"):
        score = np.where(np.isfinite(sd[:, seen]), sd[:, seen], 0).sum(1) / np.maximum(
            np.isfinite(sd[:, seen]).sum(1), 1)
    score = np.where(covered, score, np.inf) if covered.any() else score
    i0 = int(np.argmin(score))
    return i0, sd[i0]


#: A window sample farther than max(OUTLIER_MADS robust sds, OUTLIER_MIN_M) from its
#: marker's median position is a capture glitch (marker swap, ghost), not motion.
OUTLIER_MADS = 6.0
OUTLIER_MIN_M = 3e-3


def reject_outliers(window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Set gross outlier samples of a (n, M, 3) window to NaN; count them per marker.

    The distance of each sample from its marker's median position is compared with
    ``OUTLIER_MADS`` robust standard deviations (1.4826 x MAD of those distances),
    floored at ``OUTLIER_MIN_M``.  A marker that really moves has a large MAD, so its
    samples are kept and the stillness check rejects the trial.
    """
    with quiet():
        med = np.nanmedian(window, axis=0)
        d = np.linalg.norm(window - med, axis=-1)  # (n, M)
        mad = np.nanmedian(d, axis=0)
    limit = np.maximum(OUTLIER_MADS * 1.4826 * np.nan_to_num(mad), OUTLIER_MIN_M)
    bad = np.nan_to_num(d, nan=0.0) > limit
    out = window.copy()
    out[bad] = np.nan
    return out, bad.sum(0)


def mean_sd(window: np.ndarray, blocks: int = 10) -> np.ndarray:
    """Standard error (M,) [m] per coordinate of the window mean, from ten block means."""
    parts = [b for b in np.array_split(window, blocks) if len(b)]
    with quiet():
        means = np.stack([np.nanmean(b, axis=0) for b in parts])  # (B, M, 3)
        var = np.nanvar(means, axis=0, ddof=1) / len(parts)
        return np.sqrt(np.nanmean(var, axis=-1))


@contextlib.contextmanager
def quiet():
    """Silence numpy's all-NaN slice warnings (all-NaN slices are handled explicitly)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield
