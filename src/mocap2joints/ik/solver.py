"""Inverse kinematics: joint angles from palm-frame markers, with per-frame diagnostics.

For every frame ``t`` the solver minimises

    F(q) = 1/2 sum_k w_k || p_k(q) - m_k ||^2      subject to  lower <= q <= upper

over the model's joint angles ``q`` [rad], where ``p_k(q)`` is the model position of
marker ``k`` in the palm frame S_H and ``m_k`` the measured one [m].  The solver is a
bounded Levenberg-Marquardt (Marquardt scaling ``H + lambda diag(H)``, Nielsen's damping
update, a step is accepted only if it lowers ``F``): joints on a bound whose gradient
points outwards are held, and a step that would leave the box moves the offending
joints exactly onto their bounds and re-solves the others (active set; no clamping of
an unconstrained step).  Frames are warm-started from the previous solution; a frame
that does not converge (iteration limit, RMS above ``IKConfig.max_rms_mm`` or a marker
residual above ``IKConfig.max_marker_mm``) is restarted from the neutral pose, then
mid-range, then a quarter and three quarters of every range (``IKConfig.restarts`` <= 4
of them); the first attempt that converges is kept, else the one with the lowest cost.

Missing markers (NaN) get weight 0 in that frame.  DoFs the remaining markers cannot
determine (a ~zero diagonal of ``J^T W J`` or a share in its null space) are held at
the warm-start value inside the solver, reported as NaN and flagged
(``determined = False``): never an invented value.

With ``free_root=True`` a rigid correction ``C = root_pose`` of the palm pose is
estimated jointly from all markers (palm markers included): the markers are predicted
as ``C @ p_k(q)``; ``C`` starts at identity and is updated by a left-perturbed twist,
``C <- exp(xi^) C`` with ``xi = (v [m], omega [rad])``.  ``C`` maps the corrected palm
frame into the frame the markers were given in (the Kabsch palm frame).

The per-frame loop is compiled with numba (:mod:`mocap2joints.ik._kernel`); its forward
kinematics and Jacobian are checked against Pinocchio in the tests.
"""

from __future__ import annotations

import logging
import time as _time
import weakref
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mocap2joints.angles import JointAngleTable
from mocap2joints.config import IKConfig
from mocap2joints.errors import DimensionError, IKError
from mocap2joints.ik import _kernel as K

__all__ = ["IKResult", "IKStream", "solve_ik"]

log = logging.getLogger(__name__)

AT_LIMIT_TOL = 1e-9  # [rad] a joint this close to a limit is reported at_limits

_PACK_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


@dataclass(frozen=True, eq=False)
class IKResult:
    """Joint angles and diagnostics of :func:`solve_ik`.

    Attributes
    ----------
    angles : ndarray (T, n_dof)
        Joint angles [rad], model DoF order; NaN where not determined.
    rms_mm, max_mm : ndarray (T,)
        RMS and largest residual over the markers used in the frame [mm] (NaN: none).
    residuals_mm : ndarray (T, M)
        ``||p_k(q) - m_k||`` [mm]; NaN for missing markers.
    worst_marker : ndarray (T,) int
        Index of the marker with the largest residual (-1: none).
    iterations : ndarray (T,) int
        LM trial steps (all attempts of the frame).
    converged : ndarray (T,) bool
        Met a stopping tolerance with RMS <= ``IKConfig.max_rms_mm`` and every marker
        residual <= ``IKConfig.max_marker_mm``.
    at_limits : ndarray (T, n_dof) bool
        Joint on a limit (within 1e-9 rad).
    determined : ndarray (T, n_dof) bool
        The frame's markers determine that DoF.
    root_pose : ndarray (T, 4, 4) or None
        With ``free_root``: the palm correction ``C`` (corrected palm -> input frame);
        NaN where the markers do not determine it.
    root_determined : ndarray (T,) bool or None
        With ``free_root``: all six correction DoFs determined.
    dof_names, marker_names : tuple of str
    elapsed_s : float
        Wall time of the compiled solve [s] (the first call of a session also includes
        numba's compilation or cache load).
    config : IKConfig
    """

    angles: np.ndarray
    rms_mm: np.ndarray
    max_mm: np.ndarray
    residuals_mm: np.ndarray
    worst_marker: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    at_limits: np.ndarray
    determined: np.ndarray
    root_pose: np.ndarray | None
    root_determined: np.ndarray | None
    dof_names: tuple[str, ...]
    marker_names: tuple[str, ...]
    elapsed_s: float = 0.0
    config: IKConfig = field(default_factory=IKConfig)

    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return self.angles.shape[0]

    def summary(self) -> dict[str, Any]:
        """Aggregate diagnostics (plain JSON-serialisable dict)."""
        T = self.n_frames
        rms = self.rms_mm[np.isfinite(self.rms_mm)]
        mx = self.max_mm[np.isfinite(self.max_mm)]

        def pct(a, p):
            return float(np.percentile(a, p)) if a.size else float("nan")

        return {
            "frames": T,
            "converged_pct": 100.0 * float(self.converged.mean()) if T else float("nan"),
            "frames_with_undetermined_dof": int((~self.determined).any(axis=1).sum()),
            "dof_determined_pct": 100.0 * float(self.determined.mean()) if T else float("nan"),
            "rms_mm_p50": pct(rms, 50), "rms_mm_p95": pct(rms, 95),
            "rms_mm_max": float(rms.max()) if rms.size else float("nan"),
            "max_mm_p50": pct(mx, 50), "max_mm_p95": pct(mx, 95),
            "max_mm_max": float(mx.max()) if mx.size else float("nan"),
            "iterations_mean": float(self.iterations.mean()) if T else float("nan"),
            "at_limits_pct": 100.0 * float(self.at_limits.mean()) if T else float("nan"),
            "elapsed_s": float(self.elapsed_s),
            "frames_per_s": float(T / self.elapsed_s) if self.elapsed_s > 0 else float("nan"),
        }

    def to_table(self, time, meta: dict | None = None) -> JointAngleTable:
        """A :class:`JointAngleTable` (angles [rad]) with the per-frame quality columns.

        Parameters
        ----------
        time : ndarray (T,)
            Sample times [s].
        meta : dict, optional
            Merged into the table metadata (after the IK entries).
        """
        quality = {"rms_mm": self.rms_mm, "max_mm": self.max_mm,
                   "converged": self.converged, "iterations": self.iterations,
                   "worst_marker": self.worst_marker}
        info = {"angle_unit": "rad", "quality_units": {"rms_mm": "mm", "max_mm": "mm"},
                "marker_names": list(self.marker_names), "ik": self.summary(),
                "ik_config": {k: getattr(self.config, k) for k in self.config.__dataclass_fields__},
                "free_root": self.root_pose is not None}
        info.update(meta or {})
        return JointAngleTable(self.angles, self.dof_names, np.asarray(time, float),
                               quality, info)


def _packed(model, free_root: bool) -> K.PackedTree:
    per = _PACK_CACHE.setdefault(model, {})
    if free_root not in per:
        try:
            per[free_root] = K.pack_tree(model.tree, model.lower, model.upper,
                                         free_root=free_root)
        except ValueError as exc:
            raise IKError(f"{model.source}: cannot set up IK: {exc}") from None
    return per[free_root]


def _check_weights(model, weights, n_frames: int):
    """Validated marker weights: (M,) or (T, M) float array (default: the marker set's)."""
    M = model.n_markers
    if weights is None:
        return np.asarray(model.markerset.weights, float)
    w = np.asarray(weights, float)
    if w.shape not in ((M,), (n_frames, M)):
        raise DimensionError(f"weights must have shape ({M},) or ({n_frames}, {M}), "
                             f"got {w.shape}")
    if not (np.isfinite(w).all() and (w >= 0).all()):
        raise IKError("IK weights must be finite and >= 0")
    return w


def _check_q0(model, q0) -> np.ndarray:
    if q0 is None:
        q0 = model.neutral()
    q0 = np.asarray(q0, float)
    if q0.shape != (model.n_dof,) or not np.isfinite(q0).all():
        raise DimensionError(f"q0 must be {model.n_dof} finite angles [rad] in the order "
                             f"{', '.join(model.dof_names)}, got shape {q0.shape}")
    return np.clip(q0, model.lower, model.upper)


def _check_markers(model, markers) -> np.ndarray:
    M = model.n_markers
    X = np.asarray(markers, float)
    if X.ndim != 3 or X.shape[1:] != (M, 3):
        raise DimensionError(f"markers must have shape (T, {M}, 3) in the order "
                             f"{', '.join(model.marker_names)}, got {np.shape(markers)}")
    return X


def _kernel_inputs(X: np.ndarray, w: np.ndarray):
    """Kernel arrays of one block: zeroed markers, weights (0: missing), valid, partial."""
    T, M = X.shape[:2]
    valid = np.isfinite(X).all(axis=2)
    if valid.all():  # no marker missing: no masking (the same arrays, fewer passes)
        # writeable C-ordered arrays, as below: one kernel signature (order "K" made W
        # F-ordered, ascontiguousarray a read-only view at T = 1, and a caller's read-only
        # X, e.g. a memory-mapped file, stayed read-only: other compiled kernels, built
        # mid-run when numba's cache holds only the first)
        W = np.array(np.broadcast_to(w, (T, M)), dtype=float, order="C")
        Xz = np.ascontiguousarray(X, dtype=float)
        if not Xz.flags.writeable:
            Xz = Xz.copy()
    else:
        W = np.ascontiguousarray(np.where(valid, np.broadcast_to(w, (T, M)), 0.0))
        Xz = np.ascontiguousarray(np.where(valid[..., None], X, 0.0))
    partial = np.ascontiguousarray((W == 0).any(axis=1))
    return Xz, W, valid, partial


def _cold_starts(model, pk) -> np.ndarray:
    span = model.upper - model.lower
    cold = [model.neutral(), model.lower + 0.5 * span, model.lower + 0.25 * span,
            model.lower + 0.75 * span]
    return np.ascontiguousarray(pk.to_joint(np.stack(cold)))


def _solve(pk, Xz, W, valid, partial, q_warm, starts, config, Q, C, resid, iters, conv, det,
           trace=None, split=True) -> float:
    """Run the compiled solver on one block (outputs written in place); wall time [s]."""
    settings = K.KSettings(int(config.max_iter), float(config.tol_step), float(config.tol_cost),
                           float(config.damping), int(config.restarts),
                           float(config.max_rms_mm) * 1e-3, float(config.max_marker_mm) * 1e-3)
    args = (K.KFrames(Xz, W, valid, partial), q_warm, starts, pk.kernel_tree, pk.kernel_markers,
            settings, K.KOut(Q, C, resid, iters, conv, det),
            K.KTrace(*trace) if trace is not None else K.empty_trace(pk.n_joints),
            pk.split if split else pk.split._replace(on=False))
    _announce_compile(args)
    t0 = _time.perf_counter()
    K.solve_batch(*args)
    return _time.perf_counter() - t0


def _kernel_cached(args, disp=None) -> bool:
    """The compiled kernel (``disp``: default the IK kernel) for ``args`` is ready.

    Ready: loaded in this process or in numba's disk cache for these argument types.
    Cheap (the argument types and one small index file); on any doubt it says True.
    """
    disp = K.solve_batch if disp is None else disp
    try:
        import numba

        sig = tuple(numba.typeof(a) for a in args)
        if sig in disp.overloads:
            return True
        cache = getattr(disp, "_cache", None)
        if cache is None or not hasattr(cache, "_cache_file"):
            return True
        key = cache._index_key(sig, disp.targetctx.codegen())  # type: ignore[attr-defined]
        return key in cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 - numba internals changed: say nothing
        return True


def _announce_compile(args) -> None:
    """One warning line (the CLI shows it on stderr) before numba compiles the kernel."""
    if not _kernel_cached(args):
        log.warning("compiling the IK kernel with numba: once per installation (about a "
                    "minute on an idle core, longer on a busy machine); later runs load it "
                    "from numba's cache")


class IKStream:
    """Solve a long recording block by block into one preallocated :class:`IKResult`.

    Blocks must be given in order (``start`` = frames solved so far); the warm start
    carries over from one block to the next, so the result is that of
    :func:`solve_ik` on the whole recording (the same frames in the same order),
    while only one block's temporaries exist at a time.

    Parameters
    ----------
    model : HandModel
        Kinematic model.
    n_frames : int
        Frames T of the whole recording.
    config, weights, q0, free_root
        As in :func:`solve_ik` (``weights`` of shape (T, M) are sliced per block).
    warm_state : ndarray, optional
        Instead of ``q0``: the :attr:`warm_state` of another stream, which this one
        continues exactly (the next frames of a recording solved elsewhere).
    """

    def __init__(self, model, n_frames: int, /, *, config: IKConfig | None = None,
                 weights=None, q0=None, free_root: bool = False,
                 warm_state: np.ndarray | None = None):
        self.model = model
        self.config = config or IKConfig()
        self.free_root = bool(free_root)
        self.n_frames = T = int(n_frames)
        self._pk = pk = _packed(model, self.free_root)
        self._w = _check_weights(model, weights, T)
        if warm_state is None:
            self._q_warm = pk.to_joint(_check_q0(model, q0))
        else:
            self._q_warm = np.array(warm_state, dtype=float)
            if self._q_warm.shape != (pk.n_joints,) or not np.isfinite(self._q_warm).all():
                raise DimensionError(f"warm_state must be {pk.n_joints} finite values (an "
                                     f"IKStream.warm_state), got shape {self._q_warm.shape}")
        self._starts = _cold_starts(model, pk)
        self._done = 0
        self._elapsed = 0.0
        self._split = True  # per-chain solve first (False: whole-tree attempts only)
        n, M = model.n_dof, model.n_markers
        # np.empty/np.zeros: pages become resident only when a block writes them
        self.angles = np.empty((T, n))
        self.rms_mm = np.empty(T)
        self.max_mm = np.empty(T)
        self.residuals_mm = np.empty((T, M))
        self.worst_marker = np.empty(T, np.int64)
        self.iterations = np.zeros(T, np.int64)
        self.converged = np.zeros(T, np.bool_)
        self.at_limits = np.empty((T, n), np.bool_)
        self.determined = np.empty((T, n), np.bool_)
        self.root_pose = np.empty((T, 4, 4)) if self.free_root else None
        self.root_determined = np.empty(T, np.bool_) if self.free_root else None

    @property
    def warm_state(self) -> np.ndarray:
        """The warm start of the next frame (a copy; packed joint order [rad]).

        Includes the values of DoFs held while undetermined, so a stream created with
        ``warm_state=`` continues this one exactly.
        """
        return self._q_warm.copy()

    def solve(self, start: int, markers: np.ndarray, /) -> None:
        """Solve frames ``start : start + len(markers)`` (markers (n, M, 3) [m], S_H)."""
        X = _check_markers(self.model, markers)
        n = X.shape[0]
        if start != self._done or start + n > self.n_frames:
            raise IKError(f"IK blocks must follow each other: expected frames from "
                          f"{self._done}, got {start}:{start + n} of {self.n_frames}")
        s, e = start, start + n
        pk, model = self._pk, self.model
        w = self._w[s:e] if self._w.ndim == 2 else self._w
        Xz, W, valid, partial = _kernel_inputs(X, w)
        Q = np.empty((n, pk.n_joints))
        C = np.empty((n, 3, 4))
        det = np.zeros((n, pk.n_vars), np.bool_)
        res_mm = self.residuals_mm[s:e]
        self._elapsed += _solve(pk, Xz, W, valid, partial, self._q_warm, self._starts,
                                self.config, Q, C, res_mm, self.iterations[s:e],
                                self.converged[s:e], det, split=self._split)
        res_mm *= 1e3  # [m] -> [mm]
        r0 = pk.r0
        angles = self.angles[s:e]
        angles[...] = pk.to_dof(Q)
        determined = self.determined[s:e]
        determined[...] = pk.to_dof(det[:, r0:])
        angles[~determined] = np.nan
        used = np.isfinite(res_mm) & (W > 0)
        rms, mx, worst = self.rms_mm[s:e], self.max_mm[s:e], self.worst_marker[s:e]
        if used.all():  # every marker used in every frame: the NaN-free statistics
            rms[:] = np.sqrt(np.sum(res_mm ** 2, axis=1) / used.shape[1])
            mx[:] = np.max(res_mm, axis=1)
            worst[:] = np.argmax(res_mm, axis=1)
            has = np.zeros(n, np.bool_)
        else:
            ru = np.where(used, res_mm, np.nan)
            n_used = used.sum(axis=1)
            has = n_used > 0
            rms[:] = np.nan
            mx[:] = np.nan
            worst[:] = -1
        if has.any():
            rms[has] = np.sqrt(np.nansum(ru[has] ** 2, axis=1) / n_used[has])
            mx[has] = np.nanmax(ru[has], axis=1)
            worst[has] = np.nanargmax(ru[has], axis=1)
        eps = AT_LIMIT_TOL
        self.at_limits[s:e] = determined & ((angles <= model.lower + eps)
                                            | (angles >= model.upper - eps))
        if self.root_determined is not None and self.root_pose is not None:  # free_root
            root_det = self.root_determined[s:e]
            root_det[:] = det[:, :6].all(axis=1)
            pose = self.root_pose[s:e]
            pose[:, :3, :] = C
            pose[:, 3, :3] = 0.0
            pose[:, 3, 3] = 1.0
            pose[~root_det] = np.nan
        self._done = e

    def result(self) -> IKResult:
        """The :class:`IKResult` of all frames (every block must have been solved)."""
        if self._done != self.n_frames:
            raise IKError(f"IK solved {self._done} of {self.n_frames} frames; solve every "
                          "block before asking for the result")
        T = self.n_frames
        n_bad = int((~self.converged).sum())
        if n_bad:
            log.info("IK: %d of %d frames did not converge", n_bad, T)
        return IKResult(self.angles, self.rms_mm, self.max_mm, self.residuals_mm,
                        self.worst_marker, self.iterations, self.converged, self.at_limits,
                        self.determined, self.root_pose, self.root_determined,
                        tuple(self.model.dof_names), tuple(self.model.marker_names),
                        self._elapsed, self.config)


def solve_ik(model, markers: np.ndarray, /, *, config: IKConfig | None = None, weights=None,
             q0=None, free_root: bool = False) -> IKResult:
    """Joint angles of every frame by bounded Levenberg-Marquardt (see module docstring).

    Parameters
    ----------
    model : HandModel
        Kinematic model (limits, marker frames); not modified.
    markers : ndarray (T, M, 3)
        Markers in the palm frame S_H [m], in ``model.marker_names`` order; NaN = missing.
    config : IKConfig, optional
        Iterations, tolerances, damping, restarts, RMS threshold.
    weights : ndarray (M,) or (T, M), optional
        Marker weights ``w_k`` (default: the marker set's weights).
    q0 : ndarray (n_dof,), optional
        Warm start of the first frame [rad] (default: ``model.neutral()``).
    free_root : bool
        Also estimate a rigid palm correction (``IKResult.root_pose``) from all markers.

    Returns
    -------
    IKResult

    Raises
    ------
    DimensionError
        Wrong array shapes.
    IKError
        Invalid weights or a kinematic tree the kernel cannot handle.

    See Also
    --------
    IKStream : the same solve, block by block (long recordings, bounded memory).
    """
    X = _check_markers(model, markers)
    stream = IKStream(model, X.shape[0], config=config, weights=weights, q0=q0,
                      free_root=free_root)
    stream.solve(0, X)
    return stream.result()


def _solve_ik_whole(model, markers: np.ndarray, /, **kwargs) -> IKResult:
    """:func:`solve_ik` without the per-chain solve: every frame by the whole-tree LM.

    The reference of the tests and benchmarks for the per-chain solve (same optimum).
    """
    X = _check_markers(model, markers)
    stream = IKStream(model, X.shape[0], **kwargs)
    stream._split = False
    stream.solve(0, X)
    return stream.result()


def _debug_trace(model, markers, /, *, config: IKConfig | None = None, weights=None, q0=None,
                 free_root: bool = False) -> dict[str, np.ndarray]:
    """LM trace of the first frame's first attempt (tests and debugging).

    Returns
    -------
    dict
        ``cost`` (K,) trial costs ``F`` [m^2] (entry 0: start), ``q`` (K, n_dof) trial
        joint angles [rad] (DoF order), ``accepted`` (K,) bool; K = iterations + 1.
    """
    config = config or IKConfig()
    X = _check_markers(model, np.asarray(markers, float)[None] if np.ndim(markers) == 2
                       else markers)
    T, M = X.shape[:2]
    pk = _packed(model, free_root)
    w = _check_weights(model, weights, T)
    Xz, W, valid, partial = _kernel_inputs(X, w)
    n = config.max_iter + 1
    hc, hq, ha = np.zeros(n), np.zeros((n, pk.n_joints)), np.full(n, -1, np.int8)
    _solve(pk, Xz, W, valid, partial, pk.to_joint(_check_q0(model, q0)), _cold_starts(model, pk),
           config, np.empty((T, pk.n_joints)), np.empty((T, 3, 4)), np.empty((T, M)),
           np.zeros(T, np.int64), np.zeros(T, np.bool_), np.zeros((T, pk.n_vars), np.bool_),
           trace=(hc, hq, ha))
    last = int(np.count_nonzero(ha >= 0))  # unrecorded entries stay -1
    return {"cost": hc[:last].copy(), "q": pk.to_dof(hq[:last]),
            "accepted": ha[:last] == 1}
