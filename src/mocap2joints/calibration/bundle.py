"""The many-frame MAP problem of calibration and its block-sparse Levenberg-Marquardt solver.

Unknowns
--------
* **shared** ``s`` (size ``p``) — the subject's geometry, an affine function
  ``s = s_a + A z`` of the solved variables ``z`` (``A = I`` for the full fit; a single
  column for the uniform hand-size pre-fit; no column for pose-only fits);
* **per frame** ``y_f = [q_f (n_dof), dphi_f (3), dt_f (3)]`` — the joint angles and a
  rigid correction of the palm registration (a left rotation increment applied to
  ``R_f`` and a translation ``t_f``: the registered markers of a frame carry the error of
  a Kabsch registration onto the *nominal* palm offsets, which the fit also adjusts).

Objective (MAP, Gaussian priors, bounds)::

    sum_f sum_k w_k ||R_f P_k(s, q_f) + t_f - m_fk||^2 / sigma^2
      + sum_i (s_i - mu_i)^2 / sd_i^2 + sum_f sum_j (q_fj - nu_fj)^2 / tau_fj^2

subject to ``lo <= q_f <= hi`` (joint limits) and bounds on ``s`` (lengths).

Solver
------
The Jacobian is block-sparse: every frame's residuals depend on ``z`` and on its own
``y_f`` only (an "arrowhead" normal matrix, as in bundle adjustment).  Each
Levenberg-Marquardt step eliminates the per-frame blocks by the Schur complement::

    S = H_zz - sum_f H_zf H_ff^-1 H_fz,   S dz = -(g_z - sum_f H_zf H_ff^-1 g_f),
    dy_f = -H_ff^-1 (g_f + H_fz dz)

costing ``O(F (n_y^3 + n_y^2 p) + p^3)`` instead of ``O((F n_y + p)^3)``; with 40
frames, ``p ~ 80`` and ``n_y = 21`` this is about 50 times fewer operations than a dense
solve.  ``scipy.optimize.least_squares`` (``trf`` with ``jac_sparsity``) was the
alternative: its dense ``exact`` trust region ignores the structure and its ``lsmr``
solver converges poorly on the badly scaled columns (angles [rad] next to offsets
[m]); the Schur step here is exact and also yields the Laplace covariance for free.
Bounds are handled by projection with an active set: a variable at a bound whose
gradient points outward is held for that step.

Laplace covariance
------------------
At the optimum, the posterior covariance of ``z`` is ``S^-1`` (undamped, no active
set: the Gaussian approximation of the posterior) and that of frame ``f``'s pose
``H_ff^-1 + H_ff^-1 H_fz S^-1 H_zf H_ff^-1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Frames", "Geometry", "BundleResult", "solve_bundle", "frames_terms", "rotvec_matrix", "N_POSE"]

N_POSE = 6  #: per-frame palm correction: rotation increment (3) and translation (3)


def rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector ``v`` (3,) [rad] (Rodrigues)."""
    th = float(np.linalg.norm(v))
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]], float)
    if th < 1e-12:
        return np.eye(3) + K
    K /= th
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def rotvec_matrices(V: np.ndarray) -> np.ndarray:
    """Rotation matrices (F, 3, 3) of rotation vectors ``V`` (F, 3): :func:`rotvec_matrix` of each."""
    th = np.linalg.norm(V, axis=1)
    K = _skew(V)
    small = th < 1e-12
    Kn = K / np.where(small, 1.0, th)[:, None, None]
    rot = (np.eye(3) + np.sin(th)[:, None, None] * Kn
           + (1 - np.cos(th))[:, None, None] * (Kn @ Kn))
    return np.where(small[:, None, None], np.eye(3) + K, rot)


def _skew(P: np.ndarray) -> np.ndarray:
    """Skew matrices (M, 3, 3) of the rows of ``P`` (M, 3)."""
    S = np.zeros((len(P), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -P[:, 2], P[:, 1], -P[:, 0]
    return S - S.transpose(0, 2, 1)


class Geometry:
    """Marker positions of the shared parameters ``s`` and one frame's angles ``q``.

    Parameters
    ----------
    free_view : ParametricView
        View with ``tie_along=False`` (every non-palm marker coordinate free).
    tied_view : ParametricView
        View with ``tie_along=True`` (its ``tie`` / ``frac``: along-bone fractions).

    Notes
    -----
    Shared vector ``s = [L (nL), b (nB), d (3 per non-palm marker), c_palm (3 per palm
    marker)]``.  A non-palm marker's coordinates in its link basis ``(u, v1, v2)`` are
    ``d`` except the along-bone coordinate of a marker on a link with a bone length,
    which is ``f L + d`` (nominal fraction ``f``: the marker keeps its place relative to
    the joints when the bone is longer, and ``d`` is its placement error).  Palm markers
    are points of the palm (root) link, ``c_palm`` in root coordinates.
    """

    def __init__(self, free_view, tied_view):
        v = free_view
        self.view = v
        self.n, self.nL, self.nB = v.n, v.nL, v.nB
        ms = v.model.markerset
        self.palm_idx = np.array(ms.palm_indices, int)
        self.n_palm = len(self.palm_idx)
        self.nD = v.nC
        self.p = self.nL + self.nB + self.nD + 3 * self.n_palm
        # view theta (minus angles) = G s
        nv = self.nL + self.nB + self.nD
        G = np.zeros((nv, self.p))
        G[:, :nv] = np.eye(nv)
        for c, (m, d) in enumerate(v.coef_index):
            if d == 0 and tied_view.tie[m] >= 0:
                G[self.nL + self.nB + c, tied_view.tie[m]] = tied_view.frac[m]
        self.G = G
        self.frac = np.where(tied_view.tie >= 0, tied_view.frac, 0.0)
        self.tie = tied_view.tie

    def nominal(self) -> np.ndarray:
        """Nominal ``s`` (model lengths, bases, offsets: placement errors ``d`` = 0)."""
        v = self.view
        th = v.nominal()
        s = np.zeros(self.p)
        s[:self.nL + self.nB] = th[v.n:v.c0]
        for c, (m, d) in enumerate(v.coef_index):
            val = v.coef0[m, d]
            if d == 0 and self.tie[m] >= 0:
                val -= self.frac[m] * v.L0[self.tie[m]]
            s[self.nL + self.nB + c] = val
        s[self.nL + self.nB + self.nD:] = v.model.markerset.offsets[self.palm_idx].ravel()
        return s

    def scaled(self, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """``(s_a, s_b)`` with ``s_a + k s_b`` the nominal hand scaled by ``k``.

        Lengths and bases scale; along-bone coordinates of markers on terminal links and
        the palm markers' in-plane (``x y``) coordinates scale; dorsal heights and lateral
        offsets (skin) do not.  ``scale`` is unused (the map is linear in ``k``).
        """
        del scale
        v = self.view
        s0 = self.nominal()
        sb = np.zeros(self.p)
        sb[:self.nL + self.nB] = s0[:self.nL + self.nB]
        for c, (m, d) in enumerate(v.coef_index):
            if d == 0 and self.tie[m] < 0:
                sb[self.nL + self.nB + c] = s0[self.nL + self.nB + c]
        off = self.nL + self.nB + self.nD
        for i in range(self.n_palm):
            sb[off + 3 * i:off + 3 * i + 2] = s0[off + 3 * i:off + 3 * i + 2]
        return s0 - sb, sb

    def view_theta(self, s: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The view's parameter vector for ``s`` and angles ``q``."""
        return np.concatenate([q, self.G @ s])

    def palm_points(self, s: np.ndarray) -> np.ndarray:
        """Palm marker offsets (n_palm, 3) [m] in the root frame."""
        return s[self.p - 3 * self.n_palm:].reshape(-1, 3)

    def evaluate(self, s: np.ndarray, q: np.ndarray, *, jac: bool = False):
        """Markers (M, 3) in the palm frame; with ``jac`` also dP/dq (3M, n), dP/ds (3M, p)."""
        th = self.view_theta(s, q)
        if jac:
            P, J = self.view.evaluate(th, jac=True)
        else:
            P = self.view.evaluate(th)
        P = P.copy()
        P[self.palm_idx] = self.palm_points(s)
        if not jac:
            return P
        M = len(P)
        Jq = J[:, :self.n].copy()
        Js = J[:, self.n:] @ self.G
        rows = (3 * self.palm_idx[:, None] + np.arange(3)).ravel()
        Jq[rows] = 0.0
        Js[rows] = 0.0
        cols = self.p - 3 * self.n_palm + np.arange(3 * self.n_palm)
        Js[rows, cols] = 1.0
        return P, Jq.reshape(3 * M, -1), Js

    def evaluate_many(self, s: np.ndarray, Q: np.ndarray, *, A: np.ndarray | None = None,
                      jac: bool = False):
        """Markers (F, M, 3) of frames with angles ``Q`` (F, n): vectorised :meth:`evaluate`.

        With ``jac`` also ``dP/dq`` (F, 3M, n) and ``dP/dz`` (F, 3M, nz) for ``s = s_a + A
        z`` (``A`` default the identity: ``dP/ds``).
        """
        Q = np.atleast_2d(np.asarray(Q, float))
        out = self.view.evaluate_many(Q, self.G @ s, jac=jac)
        P, J = out if jac else (out, None)
        P[:, self.palm_idx] = self.palm_points(s)
        if J is None:
            return P
        F, M = P.shape[:2]
        A = np.eye(self.p) if A is None else A
        Jq = J[:, :, :self.n]
        Jz = J[:, :, self.n:] @ (self.G @ A) if A.shape[1] else np.zeros((F, 3 * M, 0))
        rows = (3 * self.palm_idx[:, None] + np.arange(3)).ravel()
        Jq[:, rows] = 0.0
        Jz[:, rows] = 0.0
        cols = self.p - 3 * self.n_palm + np.arange(3 * self.n_palm)
        if A.shape[1]:
            Jz[:, rows] = A[cols]
        return P, Jq, Jz

    def offsets(self, s: np.ndarray) -> np.ndarray:
        """Marker offsets (M, 3) [m] in their link frames."""
        th = self.view_theta(s, np.zeros(self.n))
        out = self.view.offsets(th)
        out[self.palm_idx] = self.palm_points(s)
        return out


@dataclass(eq=False)
class Frames:
    """Registered markers of the frames in the fit.

    Attributes
    ----------
    target : ndarray (F, M, 3)
        Markers in the (nominal-offset) palm frame [m]; NaN = not measured.
    weight : ndarray (F, M)
        Data weights ``w_k / sigma^2`` [1/m^2] (0: not in the data term).
    q0 : ndarray (F, n_dof)
        Starting angles [rad].
    prior_mean, prior_sd : ndarray (F, n_dof)
        Angle priors [rad].
    """

    target: np.ndarray
    weight: np.ndarray
    q0: np.ndarray
    prior_mean: np.ndarray
    prior_sd: np.ndarray
    R: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    t: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self):
        F = len(self.target)
        if len(self.R) != F:
            self.R = np.broadcast_to(np.eye(3), (F, 3, 3)).copy()
            self.t = np.zeros((F, 3))

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return len(self.target)


@dataclass(frozen=True, eq=False)
class BundleResult:
    """Solution of :func:`solve_bundle`.

    Attributes
    ----------
    z : ndarray (nz,)
        Solved shared variables; ``s = s_a + A z``.
    q : ndarray (F, n_dof)
        Angles [rad].
    R, t : ndarray (F, 3, 3), (F, 3)
        Palm corrections (``m ~ R P + t``).
    cov_z : ndarray (nz, nz)
        Laplace covariance of ``z``.
    sd_q : ndarray (F, n_dof)
        Laplace sds of the angles [rad] (marginal, shared parameters included).
    residuals : ndarray (F, M, 3)
        ``R P + t - m`` [m] (NaN where not measured).
    cost : float
        Final objective (half of it, as ``0.5 ||r||^2``).
    iterations : int
    converged : bool
    """

    z: np.ndarray
    q: np.ndarray
    R: np.ndarray
    t: np.ndarray
    cov_z: np.ndarray
    sd_q: np.ndarray
    residuals: np.ndarray
    cost: float
    iterations: int
    converged: bool


@dataclass(frozen=True, eq=False)
class _Problem:
    """The fixed parts of one MAP problem: geometry, shared-variable map, priors, bounds."""

    geom: Geometry
    s_a: np.ndarray
    A: np.ndarray
    z_prior: tuple[np.ndarray, np.ndarray] | None
    z_bounds: tuple[np.ndarray, np.ndarray]
    q_bounds: tuple[np.ndarray, np.ndarray]

    @property
    def nz(self) -> int:
        """Number of solved shared variables."""
        return self.A.shape[1]

    def shared(self, z: np.ndarray) -> np.ndarray:
        """``s = s_a + A z``."""
        return self.s_a + self.A @ z


@dataclass(frozen=True, eq=False)
class _Normal:
    """Cost, gradient and Gauss-Newton normal matrix in arrowhead blocks."""

    cost: float
    Hzz: np.ndarray  # (nz, nz)
    gz: np.ndarray  # (nz,)
    Hff: np.ndarray  # (F, ny, ny)
    Hzf: np.ndarray  # (F, nz, ny)
    gf: np.ndarray  # (F, ny)


def frames_terms(geom: Geometry, s: np.ndarray, A: np.ndarray, fr: Frames):
    """Whitened data residuals (F, 3M) and Jacobians wrt ``y_f`` (F, 3M, ny), ``z`` (F, 3M, nz).

    All frames at once, for shared parameters ``s = s_a + A z``: rows ``3m:3m+3`` of
    frame ``f`` are ``sqrt(w_fm) (R_f P_fm + t_f - m_fm)``, markers not measured
    (weight 0) giving zero rows.  The MAP problem (:func:`solve_bundle`) and the
    leave-one-marker-out check of ``calibration/fit.py`` (one frame) both use it.
    """
    P, Jq, Jz = geom.evaluate_many(s, fr.q0, A=A, jac=True)
    F, M = P.shape[:2]
    sw = np.sqrt(np.where(fr.weight > 0, fr.weight, 0.0))[:, :, None, None]  # (F, M, 1, 1)
    X = P @ fr.R.transpose(0, 2, 1)
    r = (X + fr.t[:, None] - np.nan_to_num(fr.target)) * sw[..., 0]
    Jy = np.empty((F, M, 3, geom.n + N_POSE))
    Jy[..., :geom.n] = fr.R[:, None] @ Jq.reshape(F, M, 3, -1)
    Jy[..., geom.n:geom.n + 3] = -_skew(X.reshape(-1, 3)).reshape(F, M, 3, 3)
    Jy[..., geom.n + 3:] = np.eye(3)
    Jy *= sw
    Jz = (fr.R[:, None] @ Jz.reshape(F, M, 3, -1)) * sw
    return r.reshape(F, 3 * M), Jy.reshape(F, 3 * M, -1), Jz.reshape(F, 3 * M, -1)


def _linearise(pb: _Problem, z: np.ndarray, fr: Frames) -> _Normal:
    """Cost and its Gauss-Newton blocks at ``(z, fr)`` (data, angle priors, shared prior)."""
    geom, A, nz = pb.geom, pb.A, pb.nz
    n = geom.n
    s = pb.shared(z)
    r, Jy, Jz = frames_terms(geom, s, A, fr)
    rp = (fr.q0 - fr.prior_mean) / fr.prior_sd
    cost = 0.5 * (float(np.sum(r * r)) + float(np.sum(rp * rp)))
    JyT = Jy.transpose(0, 2, 1)
    Hff = JyT @ Jy
    d = np.arange(n)
    Hff[:, d, d] += 1.0 / fr.prior_sd ** 2
    gf = (JyT @ r[:, :, None])[..., 0]
    gf[:, :n] += rp / fr.prior_sd
    if nz:
        Hzf = np.einsum("fri,frj->fij", Jz, Jy, optimize=True)
        Jz2 = Jz.reshape(-1, nz)
        Hzz = Jz2.T @ Jz2
        gz = Jz2.T @ r.ravel()
    else:
        Hzf = np.zeros((fr.n_frames, 0, n + N_POSE))
        Hzz, gz = np.zeros((0, 0)), np.zeros(0)
    if pb.z_prior is not None and nz:
        mu, sd = pb.z_prior
        rz = (s - mu) / sd
        Jpz = A / sd[:, None]
        cost += 0.5 * rz @ rz
        Hzz += Jpz.T @ Jpz
        gz += Jpz.T @ rz
    return _Normal(float(cost), Hzz, gz, Hff, Hzf, gf)


def _cost(pb: _Problem, z: np.ndarray, fr: Frames) -> float:
    """The MAP objective at ``(z, fr)`` (without derivatives)."""
    s = pb.shared(z)
    P = pb.geom.evaluate_many(s, fr.q0)
    w = np.where(fr.weight > 0, fr.weight, 0.0)
    d = P @ fr.R.transpose(0, 2, 1) + fr.t[:, None] - np.nan_to_num(fr.target)
    c = 0.5 * float(np.sum(w[..., None] * d * d))
    rp = (fr.q0 - fr.prior_mean) / fr.prior_sd
    c += 0.5 * float(np.sum(rp * rp))
    if pb.z_prior is not None and pb.nz:
        rz = (s - pb.z_prior[0]) / pb.z_prior[1]
        c += 0.5 * float(rz @ rz)
    return c


def _trial_step(pb: _Problem, z: np.ndarray, fr: Frames, nm: _Normal,
                lam: float) -> tuple[np.ndarray, Frames]:
    """One damped step, projected onto the bounds (active set: bounds pushed outward)."""
    n = pb.geom.n
    zlo, zhi = pb.z_bounds
    qlo, qhi = pb.q_bounds
    gq = nm.gf[:, :n]
    act_z = ((z <= zlo + 1e-12) & (nm.gz > 0)) | ((z >= zhi - 1e-12) & (nm.gz < 0))
    act_q = ((fr.q0 <= qlo + 1e-12) & (gq > 0)) | ((fr.q0 >= qhi - 1e-12) & (gq < 0))
    dz, dy = _schur_step(nm.Hzz, nm.gz, nm.Hff, nm.Hzf, nm.gf, lam, act_z, act_q)
    z_new = np.clip(z + dz, zlo, zhi)
    q_new = np.clip(fr.q0 + dy[:, :n], qlo, qhi)
    R_new = rotvec_matrices(dy[:, n:n + 3]) @ fr.R
    return z_new, Frames(fr.target, fr.weight, q_new, fr.prior_mean, fr.prior_sd, R_new,
                         fr.t + dy[:, n + 3:])


def _residuals(pb: _Problem, z: np.ndarray, fr: Frames) -> np.ndarray:
    """Data residuals ``R P + t - m`` (F, M, 3) [m] (NaN where not measured)."""
    P = pb.geom.evaluate_many(pb.shared(z), fr.q0)
    return P @ fr.R.transpose(0, 2, 1) + fr.t[:, None] - fr.target


def solve_bundle(geom: Geometry, frames: Frames, *, s_a: np.ndarray, A: np.ndarray,
                 z0: np.ndarray, z_prior: tuple[np.ndarray, np.ndarray] | None,
                 z_bounds: tuple[np.ndarray, np.ndarray], q_bounds: tuple[np.ndarray, np.ndarray],
                 max_iter: int = 100, tol: float = 1e-10) -> BundleResult:
    """Minimise the MAP objective of the module docstring by block-sparse LM.

    Parameters
    ----------
    geom : Geometry
        Marker kinematics.
    frames : Frames
        Data, starting angles and angle priors; ``R, t`` start the palm corrections
        (updated copies are returned, ``frames`` is not modified).
    s_a, A : ndarray (p,), (p, nz)
        Affine map of the shared variables.
    z0 : ndarray (nz,)
        Start.
    z_prior : (mean, sd) of ``s_a + A z`` rows, or None
        Gaussian prior on ``s`` (only with ``A = I``); None: flat.
    z_bounds, q_bounds : (lower, upper)
        Bounds of ``z`` and of the angles.
    max_iter : int
        Iteration cap.
    tol : float
        Relative cost decrease that ends the iteration.

    Returns
    -------
    BundleResult
    """
    pb = _Problem(geom, s_a, A, z_prior, z_bounds, q_bounds)
    z = np.clip(np.asarray(z0, float), *z_bounds)
    fr = Frames(frames.target, frames.weight, np.clip(frames.q0.astype(float), *q_bounds),
                frames.prior_mean, frames.prior_sd, frames.R.copy(), frames.t.copy())
    lam = 1e-3
    it = 0
    converged = False
    nm = _linearise(pb, z, fr)
    for _ in range(max_iter):
        it += 1
        z_new, fr_new = _trial_step(pb, z, fr, nm, lam)
        c_new = _cost(pb, z_new, fr_new)
        if c_new < nm.cost:
            rel = (nm.cost - c_new) / max(nm.cost, 1e-300)
            z, fr = z_new, fr_new
            nm = _linearise(pb, z, fr)
            lam = max(lam / 3.0, 1e-9)
            if rel < tol:
                converged = True
                break
        else:
            lam *= 4.0
            if lam > 1e10:
                converged = True  # no descent left at machine precision
                break
    cov_z, sd_q = _laplace(nm.Hzz, nm.Hff, nm.Hzf, geom.n)
    return BundleResult(z, fr.q0, fr.R, fr.t, cov_z, sd_q, _residuals(pb, z, fr), nm.cost, it,
                        converged)


def _schur_step(Hzz, gz, Hff, Hzf, gf, lam, act_z, act_q):
    """LM step by eliminating the per-frame blocks (Marquardt scaling of the diagonal)."""
    F, ny = gf.shape
    nz = len(gz)
    n = act_q.shape[1]
    big = 1e30
    S = Hzz + lam * np.diag(np.diag(Hzz) + 1e-12)
    rhs = -gz.copy()
    S[act_z, :] = 0.0
    S[:, act_z] = 0.0
    S[act_z, act_z] = 1.0
    rhs[act_z] = 0.0
    d = np.arange(ny)
    D = Hff.copy()
    D[:, d, d] += lam * (Hff[:, d, d] + 1e-12)
    a = np.zeros((F, ny), bool)
    a[:, :n] = act_q
    D = np.where(a[:, :, None] | a[:, None, :], 0.0, D)
    D[:, d, d] = np.where(a, big, D[:, d, d])
    g = np.where(a, 0.0, gf)
    Hzf = np.where(a[:, None, :], 0.0, Hzf)
    Hzf[:, act_z, :] = 0.0
    Dinv = np.linalg.inv(D)
    if nz:
        HD = Hzf @ Dinv  # (F, nz, ny)
        S -= HD.transpose(1, 0, 2).reshape(nz, -1) @ Hzf.transpose(1, 0, 2).reshape(nz, -1).T
        rhs += (HD @ g[:, :, None]).sum(axis=0)[:, 0]
        dz = np.linalg.solve(S, rhs)
        dy = -(Dinv @ (g + (Hzf.transpose(0, 2, 1) @ dz))[:, :, None])[..., 0]
    else:
        dz = np.zeros(0)
        dy = -(Dinv @ g[:, :, None])[..., 0]
    dz[act_z] = 0.0
    return dz, dy


def _laplace(Hzz, Hff, Hzf, n):
    """Laplace covariance of ``z`` and marginal angle sds per frame."""
    nz = Hzz.shape[0]
    Dinv = np.linalg.pinv(Hff)
    if not nz:
        return np.zeros((0, 0)), np.sqrt(np.clip(np.diagonal(Dinv, axis1=1, axis2=2)[:, :n],
                                                 0, None))
    B = Hzf @ Dinv  # (F, nz, ny)
    S = Hzz - B.transpose(1, 0, 2).reshape(nz, -1) @ Hzf.transpose(1, 0, 2).reshape(nz, -1).T
    cov = np.linalg.pinv(S)
    var = np.diagonal(Dinv, axis1=1, axis2=2) + np.sum(B * (cov @ B), axis=1)
    return cov, np.sqrt(np.clip(var[:, :n], 0, None))
