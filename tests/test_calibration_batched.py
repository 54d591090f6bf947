"""Calibration's many-frame kernels: batched forward kinematics, Jacobians and Schur steps.

Oracles: the model's Pinocchio forward kinematics (one frame at a time, through
:meth:`ParametricView.evaluate`), central finite differences, and a dense solve of the
whole (un-eliminated) normal system.  Rounding is the only expected difference between
the batched and the per-frame paths (1e-12 m / 1e-12 per unit on a hand of 0.1 m).
"""

import numpy as np
import pytest

from mocap2joints.calibration.bundle import (
    Frames,
    Geometry,
    _laplace,
    _linearise,
    _Problem,
    _schur_step,
    _skew,
    frames_terms,
    rotvec_matrices,
    rotvec_matrix,
)
from mocap2joints.kinematics.model import HandModel, load_model
from mocap2joints.kinematics.parametric import ParametricView


@pytest.fixture(scope="module")
def hand():
    return load_model()


def _random_theta(view, rng):
    th = view.nominal()
    th[view.n:view.n + view.nL] *= rng.uniform(0.9, 1.1, view.nL)
    th[view.n + view.nL:] += rng.normal(0, 2e-3, view.size - view.n - view.nL)
    return th


def _random_angles(model, rng, k):
    return model.lower + rng.uniform(0, 1, (k, model.n_dof)) * (model.upper - model.lower)


@pytest.mark.parametrize("tie", [False, True])
def test_batched_markers_and_jacobian_equal_the_per_frame_pinocchio_path(hand, tie):
    rng = np.random.default_rng(11)
    v = ParametricView(hand, tie_along=tie)
    th = _random_theta(v, rng)
    Q = _random_angles(hand, rng, 9)
    P, J = v.evaluate_many(Q, th[v.n:], jac=True)
    assert P.shape == (9, hand.n_markers, 3) and J.shape == (9, 3 * hand.n_markers, v.size)
    for f, q in enumerate(Q):
        P1, J1 = v.evaluate(np.concatenate([q, th[v.n:]]), jac=True)
        assert np.max(np.abs(P[f] - P1)) < 1e-12
        assert np.max(np.abs(J[f] - J1)) < 1e-12
        assert np.array_equal(v.evaluate(np.concatenate([q, th[v.n:]])), P1)
    # and the plain marker kinematics of Pinocchio at the nominal geometry
    P0 = v.evaluate_many(Q, v.nominal()[v.n:])
    assert np.max(np.abs(P0 - hand.marker_positions_many(Q))) < 1e-12


def test_batched_jacobian_matches_finite_differences(hand):
    rng = np.random.default_rng(12)
    v = ParametricView(hand, tie_along=True)
    th = _random_theta(v, rng)
    Q = _random_angles(hand, rng, 4)
    _, J = v.evaluate_many(Q, th[v.n:], jac=True)
    h = 1e-6
    for j in range(v.size):
        if j < v.n:
            dQ = np.zeros_like(Q)
            dQ[:, j] = h
            fd = (v.evaluate_many(Q + dQ, th[v.n:]) - v.evaluate_many(Q - dQ, th[v.n:])) / (2 * h)
        else:
            e = np.zeros(v.size - v.n)
            e[j - v.n] = h
            fd = (v.evaluate_many(Q, th[v.n:] + e) - v.evaluate_many(Q, th[v.n:] - e)) / (2 * h)
        # central differences: error ~ h^2 |P'''| ~ 1e-12 x (0.1 m) -> 1e-9 is generous
        assert np.max(np.abs(fd.reshape(len(Q), -1) - J[:, :, j])) < 1e-9, j


def test_link_frames_equal_pinocchio_on_an_edited_urdf(hand):
    rng = np.random.default_rng(13)
    v = ParametricView(hand, tie_along=True)
    th = _random_theta(v, rng)
    edited = HandModel(v.urdf_text(v.lengths(th), v.bases(th)), hand.markerset)
    ve = ParametricView(edited, tie_along=True)
    Q = _random_angles(hand, rng, 5)
    R, o = ve.link_frames(Q)
    for f, q in enumerate(Q):
        T = edited.link_transforms(q)
        for k, name in enumerate(ve.links):
            assert np.max(np.abs(R[f, k] - T[name][:3, :3])) < 1e-12
            assert np.max(np.abs(o[f, k] - T[name][:3, 3])) < 1e-12


def test_batched_rotvec_matrices_equal_rodrigues():
    rng = np.random.default_rng(14)
    V = np.vstack([rng.normal(0, 1, (6, 3)), np.zeros((1, 3)), [[1e-13, 0, 0]]])
    Rb = rotvec_matrices(V)
    for v, R in zip(V, Rb, strict=True):
        assert np.max(np.abs(R - rotvec_matrix(v))) < 1e-15


def _problem(hand, rng, F):
    g = Geometry(ParametricView(hand, tie_along=False), ParametricView(hand, tie_along=True))
    s = g.nominal() + rng.normal(0, 1e-3, g.p)
    Q = _random_angles(hand, rng, F)
    target = g.evaluate_many(s, Q) + rng.normal(0, 1e-3, (F, hand.n_markers, 3))
    target[1, 3] = np.nan  # an unmeasured marker
    weight = np.where(np.isfinite(target[..., 0]), 1e6, 0.0)
    sd = np.full((F, hand.n_dof), 0.5)
    fr = Frames(target, weight, Q + rng.normal(0, 0.05, Q.shape), Q * 0.9, sd)
    fr.R[:] = rotvec_matrices(rng.normal(0, 0.05, (F, 3)))
    fr.t[:] = rng.normal(0, 1e-3, (F, 3))
    sd_s = np.full(g.p, 2e-3)
    pb = _Problem(g, np.zeros(g.p), np.eye(g.p), (g.nominal(), sd_s),
                  (np.full(g.p, -np.inf), np.full(g.p, np.inf)), (hand.lower, hand.upper))
    return g, pb, s, fr


def frame_terms(geom, s, A, fr, f, q):
    """Oracle: data residual (rows,), Jacobians wrt y_f (rows, n+6), z (rows, nz) of frame f.

    One frame through the model's Pinocchio forward kinematics
    (:meth:`Geometry.evaluate`), rows of unmeasured markers dropped.
    """
    P, Jq, Js = geom.evaluate(s, q, jac=True)
    w = fr.weight[f]
    use = w > 0
    R, t = fr.R[f], fr.t[f]
    X = P @ R.T
    r = (X + t - np.nan_to_num(fr.target[f]))[use]
    sw = np.sqrt(w[use])[:, None]
    M = len(P)
    Jq3 = np.einsum("ij,mjk->mik", R, Jq.reshape(M, 3, -1))[use]
    Jz3 = np.einsum("ij,mjk->mik", R, (Js @ A).reshape(M, 3, -1))[use]
    Jphi = -_skew(X[use])
    Jt = np.broadcast_to(np.eye(3), Jphi.shape)
    Jy = np.concatenate([Jq3, Jphi, Jt], axis=2) * sw[:, :, None]
    Jz = (Jz3 * sw[:, :, None]).reshape(3 * len(Jz3), Jz3.shape[2])
    return (r * sw).ravel(), Jy.reshape(-1, Jy.shape[2]), Jz


def test_one_frame_batch_equals_the_per_frame_oracle(hand):
    """A batch of one (as fit.py's leave-one-marker-out uses it): measured rows as the
    oracle's, the unmeasured marker's rows zero."""
    rng = np.random.default_rng(17)
    g, pb, s, fr = _problem(hand, rng, 2)
    one = Frames(fr.target[1:], fr.weight[1:], fr.q0[1:], fr.prior_mean[1:], fr.prior_sd[1:],
                 fr.R[1:], fr.t[1:])
    r, Jy, Jz = (a[0] for a in frames_terms(g, s, pb.A, one))
    rows = np.repeat(one.weight[0] > 0, 3)
    assert not rows.all()  # marker 3 is unmeasured in frame 1
    r1, Jy1, Jz1 = frame_terms(g, s, pb.A, fr, 1, fr.q0[1])
    for a, b in ((r, r1), (Jy, Jy1), (Jz, Jz1)):
        assert np.array_equal(a[~rows], np.zeros_like(a[~rows]))
        assert np.allclose(a[rows], b, rtol=1e-12, atol=1e-12 * np.abs(b).max())


def test_batched_normal_equations_equal_the_per_frame_sums(hand):
    rng = np.random.default_rng(15)
    g, pb, s, fr = _problem(hand, rng, 5)
    nm = _linearise(pb, s, fr)
    Hzz = np.diag(1 / pb.z_prior[1] ** 2)
    cost = 0.5 * np.sum(((s - pb.z_prior[0]) / pb.z_prior[1]) ** 2)
    for f in range(fr.n_frames):
        r, Jy, Jz = frame_terms(g, s, pb.A, fr, f, fr.q0[f])  # rows of measured markers only
        rp = (fr.q0[f] - fr.prior_mean[f]) / fr.prior_sd[f]
        Hff = Jy.T @ Jy + np.diag(np.r_[1 / fr.prior_sd[f] ** 2, np.zeros(6)])
        gf = Jy.T @ r + np.r_[rp / fr.prior_sd[f], np.zeros(6)]
        assert np.allclose(nm.Hff[f], Hff, rtol=1e-12, atol=1e-12 * np.abs(Hff).max())
        assert np.allclose(nm.gf[f], gf, rtol=1e-12, atol=1e-12 * np.abs(gf).max())
        assert np.allclose(nm.Hzf[f], Jz.T @ Jy, rtol=1e-12, atol=1e-12 * np.abs(Hff).max())
        Hzz = Hzz + Jz.T @ Jz
        cost += 0.5 * (r @ r + rp @ rp)
    assert np.allclose(nm.Hzz, Hzz, rtol=1e-12, atol=1e-12 * np.abs(Hzz).max())
    assert nm.cost == pytest.approx(cost, rel=1e-12)


def _dense(nm):
    """The whole normal matrix and gradient, frames' blocks after the shared ones."""
    F, ny = nm.gf.shape
    nz = len(nm.gz)
    H = np.zeros((nz + F * ny, nz + F * ny))
    H[:nz, :nz] = nm.Hzz
    for f in range(F):
        sl = slice(nz + f * ny, nz + (f + 1) * ny)
        H[sl, sl] = nm.Hff[f]
        H[:nz, sl] = nm.Hzf[f]
        H[sl, :nz] = nm.Hzf[f].T
    return H, np.concatenate([nm.gz, nm.gf.ravel()])


def test_schur_step_and_laplace_equal_a_dense_solve(hand):
    rng = np.random.default_rng(16)
    g, pb, s, fr = _problem(hand, rng, 4)
    nm = _linearise(pb, s, fr)
    H, grad = _dense(nm)
    F, ny = nm.gf.shape
    nz = len(nm.gz)
    lam = 1e-2
    # no active bounds: the Schur step is the damped dense Newton step
    dz, dy = _schur_step(nm.Hzz, nm.gz, nm.Hff, nm.Hzf, nm.gf, lam, np.zeros(nz, bool),
                         np.zeros((F, hand.n_dof), bool))
    Hd = H + lam * np.diag(np.diag(H) + 1e-12)
    x = np.linalg.solve(Hd, -grad)
    assert np.allclose(dz, x[:nz], rtol=1e-7, atol=1e-9 * np.abs(x[:nz]).max())
    assert np.allclose(dy.ravel(), x[nz:], rtol=1e-7, atol=1e-9 * np.abs(x[nz:]).max())
    # active bounds: those variables are held (removed from the dense system)
    act_z = np.zeros(nz, bool)
    act_z[[0, 7]] = True
    act_q = np.zeros((F, hand.n_dof), bool)
    act_q[1, 2] = act_q[3, [0, 5]] = True
    dz, dy = _schur_step(nm.Hzz, nm.gz, nm.Hff, nm.Hzf, nm.gf, lam, act_z, act_q)
    held = np.concatenate([act_z, np.hstack([act_q, np.zeros((F, 6), bool)]).ravel()])
    free = ~held
    x = np.zeros(len(grad))
    x[free] = np.linalg.solve(Hd[np.ix_(free, free)], -grad[free])
    assert np.all(dz[act_z] == 0) and np.all(np.abs(dy.ravel()[held[nz:]]) < 1e-20)
    assert np.allclose(dz, x[:nz], rtol=1e-7, atol=1e-9 * np.abs(x[:nz]).max())
    assert np.allclose(dy.ravel(), x[nz:], rtol=1e-7, atol=1e-9 * np.abs(x[nz:]).max())
    # Laplace: the shared block of the inverse and the angles' marginal sds
    cov, sd_q = _laplace(nm.Hzz, nm.Hff, nm.Hzf, hand.n_dof)
    C = np.linalg.inv(H)
    assert np.allclose(cov, C[:nz, :nz], rtol=1e-6, atol=1e-9 * np.abs(C[:nz, :nz]).max())
    sd_dense = np.sqrt(np.diag(C)[nz:].reshape(F, ny)[:, :hand.n_dof])
    assert np.allclose(sd_q, sd_dense, rtol=1e-6)
