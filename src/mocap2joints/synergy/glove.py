"""Measurement models of sensing gloves: ``y = H x + v``, ``v ~ N(0, R)`` (paper eq. 1).

* a *selection* glove measures some DoFs directly (``H`` rows are canonical basis
  vectors; the paper's simulated ``H_s`` measures TM, IM, MM, RM, LM);
* a real glove is *calibrated* from paired postures (paper eq. 17), given one
  posture per row like every posture matrix of the Python API;
* its noise covariance ``R`` is estimated from repeated readings of static postures
  (paper section 5.1).

``H`` maps joint angles [rad] to readings (sensor units; radians for a selection
glove), ``R`` is in readings units squared.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mocap2joints.conventions import default_dofs
from mocap2joints.deprecation import warn_deprecated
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


def selection_matrix(measured: Sequence[str], dofs: Sequence[str] | None = None) -> np.ndarray:
    """Selection matrix of the DoFs ``measured``.

    Parameters
    ----------
    measured : sequence of str
        Measured DoFs, length m; row ``i`` of ``H`` reads ``measured[i]``.
    dofs : sequence of str, optional
        All DoFs (column order), length n; default: the canonical hand.

    Returns
    -------
    ndarray, shape (m, n)
        ``H[i, dofs.index(measured[i])] = 1``, zeros elsewhere.

    Raises
    ------
    DimensionError
        Unknown, duplicated or no measured DoFs (named, with the valid names).
    """
    dofs = default_dofs(dofs)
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


def parse_H_spec(spec: str, dofs: Sequence[str] | None = None
                 ) -> tuple[np.ndarray, tuple[str, ...]]:
    """Parse ``"selection:TM,IM,MM,RM,LM"`` into a selection matrix.

    Parameters
    ----------
    spec : str
        ``"selection:"`` followed by comma-separated DoF names.
    dofs : sequence of str, optional
        Column order of ``H`` (a prior's ``dofs``); default: the canonical hand.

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
    reading_residuals : ndarray, shape (N, m)
        ``y_i - H x_i - offset`` of each calibration posture, one per row [reading units].
    rms : ndarray, shape (m,)
        RMS residual per sensor [reading units].
    rank : int
        Numerical rank of the design (the postures, with a column of ones with an
        offset).
    condition : float
        2-norm condition number of that design.
    n_postures : int
        ``N``.
    residuals : ndarray, shape (m, N)
        Deprecated: ``reading_residuals.T`` (one posture per column).
    """

    H: np.ndarray
    offset: np.ndarray
    reading_residuals: np.ndarray
    rms: np.ndarray
    rank: int
    condition: float
    n_postures: int

    @property
    def residuals(self) -> np.ndarray:
        """Deprecated: ``reading_residuals.T``, shape (m, N), one posture per column."""
        warn_deprecated("GloveCalibration.residuals (one posture per column)",
                        "GloveCalibration.reading_residuals (N, m), one posture per row",
                        stacklevel=3)
        return self.reading_residuals.T


def calibrate_glove(X=None, Y=None, /, *, postures=None, readings=None,
                    offset: bool = False) -> GloveCalibration:
    """Least-squares measurement matrix from paired postures (paper eq. 17).

    With the postures as rows ``X_r`` (N, n) and the readings as rows ``Y_r`` (N, m),
    solves ``Y_r = X_r H^T`` in the least-squares sense: the ``H`` minimising
    ``||Y_r - X_r H^T||_F``, which is the paper's ``H_g = Y ((X^T)^+)^T`` with
    ``X = X_r^T``, ``Y = Y_r^T``.  With ``offset=True`` the affine model
    ``y = H x + b`` is fitted instead (the same formula with a column of ones
    appended to ``X_r``), for sensors whose reading is not 0 at ``x = 0`` (not in
    the paper).

    Parameters
    ----------
    postures : array_like, shape (N, n)
        Ground-truth postures, one per row [rad].
    readings : array_like, shape (N, m)
        Glove readings of the same postures, one per row [reading units].
    offset : bool
        Also fit a constant reading per sensor (needs ``N >= n + 1``).
    X, Y : array_like, shape (n, N) and (m, N), positional only
        Deprecated: the same data with one posture per *column* (the paper's
        orientation); emits a :class:`DeprecationWarning`.  Pass ``postures=`` and
        ``readings=`` instead.

    Returns
    -------
    GloveCalibration

    Raises
    ------
    DimensionError
        ``postures`` and ``readings`` do not have the same number of rows N.
    EstimatorError
        ``N < n`` (``n + 1`` with offset), NaN in the data, or a rank-deficient design
        (``H`` not identifiable).
    TypeError
        Both the deprecated positional and the keyword arrays, or neither.
    """
    if X is not None or Y is not None:
        if postures is not None or readings is not None:
            raise TypeError("calibrate_glove(): pass postures=/readings= (one posture per "
                            "row) or the deprecated positional X, Y (one per column), not both")
        warn_deprecated("calibrate_glove(X, Y) with one posture per column",
                        "calibrate_glove(postures=X.T, readings=Y.T) with one posture per row")
        postures = None if X is None else np.asarray(X, float).T
        readings = None if Y is None else np.asarray(Y, float).T
    if postures is None or readings is None:
        raise TypeError("calibrate_glove() needs postures= (N, n) and readings= (N, m)")
    Xr = np.asarray(postures, float)
    Yr = np.asarray(readings, float)
    if Xr.ndim != 2 or Yr.ndim != 2 or Xr.shape[0] != Yr.shape[0]:
        raise DimensionError(f"postures {Xr.shape} and readings {Yr.shape} must be (N, n) and "
                             "(N, m) with one row per posture")
    H, b, res, rank, cond = _least_squares_glove(np.ascontiguousarray(Xr.T),
                                                 np.ascontiguousarray(Yr.T), offset=offset)
    return GloveCalibration(H=H, offset=b, reading_residuals=res.T,
                            rms=np.sqrt(np.mean(res**2, axis=1)), rank=rank, condition=cond,
                            n_postures=Xr.shape[0])


def _least_squares_glove(X: np.ndarray, Y: np.ndarray, *, offset: bool):
    """Eq. 17 on postures ``X`` (n, N) and readings ``Y`` (m, N) as columns.

    Returns ``H`` (m, n), ``offset`` (m,), residuals (m, N), rank and condition number
    of the design.
    """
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
    return H, b, Y - H @ X - b[:, None], rank, cond


def simulate_selection_glove(X, /, *, dofs: Sequence[str] | None = None,
                             measured: Sequence[str], noise_sd_rad: float = 0.0,
                             rng: np.random.Generator | None = None) -> np.ndarray:
    """Readings of a simulated selection glove: ``y = H_s x + v``, ``v ~ N(0, sd^2 I)``.

    Parameters
    ----------
    X : array_like, shape (N, n)
        True postures as rows [rad].
    dofs : sequence of str, optional
        Column names of ``X``; default: the canonical hand.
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
