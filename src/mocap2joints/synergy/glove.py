"""Measurement models of sensing gloves: ``y = H x + v``, ``v ~ N(0, R)`` (paper eq. 1).

* a *selection* glove measures some DoFs directly (``H`` rows are canonical basis
  vectors; the paper's simulated ``H_s`` measures TM, IM, MM, RM, LM);
* a real glove is *calibrated* from paired postures (paper eq. 17);
* its noise covariance ``R`` is estimated from repeated readings of static postures
  (paper section 5.1).

``H`` maps joint angles [rad] to readings (sensor units; radians for a selection
glove), ``R`` is in readings units squared.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mocap2joints.conventions import DOF_NAMES
from mocap2joints.errors import DimensionError, EstimatorError
from mocap2joints.gaussian import estimate_noise_covariance  # (moved upstream; kept here)

__all__ = [
    "selection_matrix",
    "selection_indices",
    "parse_H_spec",
    "GloveCalibration",
    "calibrate_glove",
    "estimate_noise_covariance",
    "simulate_selection_glove",
]


def selection_matrix(measured: Sequence[str], dofs: Sequence[str] = DOF_NAMES) -> np.ndarray:
    """Selection matrix of the DoFs ``measured``.

    Parameters
    ----------
    measured : sequence of str
        Measured DoFs, length m; row ``i`` of ``H`` reads ``measured[i]``.
    dofs : sequence of str
        All DoFs (column order), length n.

    Returns
    -------
    ndarray, shape (m, n)
        ``H[i, dofs.index(measured[i])] = 1``, zeros elsewhere.

    Raises
    ------
    DimensionError
        Unknown, duplicated or no measured DoFs (named, with the valid names).
    """
    dofs = tuple(dofs)
    measured = tuple(measured)
    if not measured:
        raise DimensionError("no measured DoFs given (e.g. TM,IM,MM,RM,LM)")
    unknown = [d for d in measured if d not in dofs]
    if unknown:
        raise DimensionError(f"unknown DoFs {', '.join(unknown)} (valid: {' '.join(dofs)})")
    dup = sorted({d for d in measured if measured.count(d) > 1})
    if dup:
        raise DimensionError(f"DoFs measured twice: {', '.join(dup)}")
    H = np.zeros((len(measured), len(dofs)))
    H[np.arange(len(measured)), [dofs.index(d) for d in measured]] = 1.0
    return H


def selection_indices(H, /) -> np.ndarray | None:
    """Column measured by each row if ``H`` is a selection matrix, else ``None``.

    Parameters
    ----------
    H : array_like, shape (m, n)

    Returns
    -------
    ndarray of int, shape (m,), or None
        ``None`` unless every row is a canonical basis vector and no column repeats.
    """
    H = np.asarray(H, float)
    if H.ndim != 2:
        return None
    ones = H == 1.0
    if not (np.all(ones | (H == 0.0)) and np.all(ones.sum(axis=1) == 1)):
        return None
    idx = np.argmax(ones, axis=1)
    return idx if len(set(idx.tolist())) == len(idx) else None


def parse_H_spec(spec: str, dofs: Sequence[str] = DOF_NAMES) -> tuple[np.ndarray, tuple[str, ...]]:
    """Parse ``"selection:TM,IM,MM,RM,LM"`` into a selection matrix.

    Parameters
    ----------
    spec : str
        ``"selection:"`` followed by comma-separated DoF names.
    dofs : sequence of str
        Column order of ``H``.

    Returns
    -------
    H : ndarray, shape (m, n)
    sensors : tuple of str
        Sensor names = the measured DoF names.

    Raises
    ------
    DimensionError
        Malformed spec or unknown DoFs.
    """
    kind, sep, rest = spec.partition(":")
    if kind.strip().lower() != "selection" or not sep:
        raise DimensionError(f"measurement spec {spec!r} is not 'selection:DOF,DOF,...' "
                             "(e.g. selection:TM,IM,MM,RM,LM) nor an H.csv file")
    measured = tuple(s.strip() for s in rest.split(",") if s.strip())
    return selection_matrix(measured, dofs), measured


@dataclass(frozen=True, eq=False)
class GloveCalibration:
    """Result of :func:`calibrate_glove`.

    Attributes
    ----------
    H : ndarray, shape (m, n)
        Estimated measurement matrix ``H_g`` [reading units / rad].
    offset : ndarray, shape (m,)
        Reading at ``x = 0`` [reading units]; zeros unless fitted (``offset=True``).
        Readings are modelled as ``y = H x + offset``.
    residuals : ndarray, shape (m, N)
        ``Y - H X - offset`` for the calibration postures [reading units].
    rms : ndarray, shape (m,)
        RMS residual per sensor [reading units].
    rank : int
        Numerical rank of the design (``X``, or ``[X; 1]`` with an offset).
    condition : float
        2-norm condition number of that design.
    n_postures : int
        ``N``.
    """

    H: np.ndarray
    offset: np.ndarray
    residuals: np.ndarray
    rms: np.ndarray
    rank: int
    condition: float
    n_postures: int


def calibrate_glove(X, Y, /, *, offset: bool = False) -> GloveCalibration:
    """Least-squares measurement matrix from paired postures (paper eq. 17).

    Solves ``Y = H X`` as ``H_g = Y ((X^T)^+)^T``, the ``H`` minimising
    ``||Y - H X||_F``.  With ``offset=True`` the affine model ``Y = H X + b 1^T``
    is fitted instead (the same formula applied to ``[X; 1^T]``), for sensors whose
    reading is not 0 at ``x = 0`` (not in the paper).

    Parameters
    ----------
    X : array_like, shape (n, N)
        Ground-truth postures **as columns** (the paper's orientation) [rad].
    Y : array_like, shape (m, N)
        Glove readings of the same postures, as columns [reading units].
    offset : bool
        Also fit a constant reading per sensor (needs ``N >= n + 1``).

    Returns
    -------
    GloveCalibration

    Raises
    ------
    DimensionError
        ``X`` and ``Y`` do not have the same number of columns N.
    EstimatorError
        ``N < n`` (``n + 1`` with offset), NaN in the data, or a rank-deficient design
        (``H`` not identifiable).
    """
    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[1] != Y.shape[1]:
        raise DimensionError(f"X {X.shape} and Y {Y.shape} must be (n, N) and (m, N) with "
                             "one column per posture")
    n, N = X.shape
    D = np.vstack([X, np.ones((1, N))]) if offset else X
    k = D.shape[0]
    if N < k:
        raise EstimatorError(f"glove calibration needs at least {k} postures (paper eq. 17: "
                             f"N >= n = {n}{' plus 1 for the offset' if offset else ''}), "
                             f"got N = {N}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise EstimatorError("calibration postures or readings contain NaN/inf; drop those "
                             "postures first")
    s = np.linalg.svd(D, compute_uv=False)
    rank = int(np.sum(s > s[0] * max(D.shape) * np.finfo(float).eps)) if s[0] > 0 else 0
    cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    if rank < k:
        what = "joint directions (and the offset)" if offset else "joint directions"
        raise EstimatorError(f"calibration postures span only {rank} of {k} {what} (the "
                             "design is rank-deficient), so H is not identifiable; add more "
                             "varied postures")
    G = Y @ np.linalg.pinv(D.T).T  # eq. 17 on the (augmented) design
    H, b = (G[:, :n], G[:, n]) if offset else (G, np.zeros(Y.shape[0]))
    res = Y - H @ X - b[:, None]
    return GloveCalibration(H=H, offset=b, residuals=res,
                            rms=np.sqrt(np.mean(res**2, axis=1)), rank=rank, condition=cond,
                            n_postures=N)


def simulate_selection_glove(X, /, *, dofs: Sequence[str] = DOF_NAMES,
                             measured: Sequence[str], noise_sd_rad: float = 0.0,
                             rng: np.random.Generator | None = None) -> np.ndarray:
    """Readings of a simulated selection glove: ``y = H_s x + v``, ``v ~ N(0, sd^2 I)``.

    Parameters
    ----------
    X : array_like, shape (N, n)
        True postures as rows [rad].
    dofs : sequence of str
        Column names of ``X``.
    measured : sequence of str
        Measured DoFs (paper: TM, IM, MM, RM, LM).
    noise_sd_rad : float
        Noise standard deviation per reading [rad] (paper: 7 deg = 0.122 rad).
    rng : numpy.random.Generator, optional
        Required when ``noise_sd_rad > 0``.

    Returns
    -------
    ndarray, shape (N, m)
        Readings [rad]; ``H = selection_matrix(measured, dofs)`` and
        ``R = noise_sd_rad**2 * I``.
    """
    X = np.atleast_2d(np.asarray(X, float))
    H = selection_matrix(measured, dofs)
    if X.shape[1] != H.shape[1]:
        raise DimensionError(f"X has {X.shape[1]} columns, dofs has {H.shape[1]} names")
    Y = X @ H.T
    if noise_sd_rad < 0:
        raise EstimatorError(f"noise_sd_rad must be >= 0, got {noise_sd_rad}")
    if noise_sd_rad > 0:
        if rng is None:
            raise EstimatorError("pass rng (numpy.random.default_rng(seed)) to simulate noise")
        Y = Y + rng.normal(0.0, noise_sd_rad, size=Y.shape)
    return Y
