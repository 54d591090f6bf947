"""ROM frames for calibration: the complete frames of range-of-motion trials, picked for diversity.

Every frame of the ROM trials is registered onto the nominal palm markers; the
complete ones form a pool from which a greedy farthest-point order, taking turns
between the chains, picks the frames the fit uses and the frames held out for its
cross-validated residuals.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from mocap2joints.config import CalibrationConfig, PalmConfig
from mocap2joints.kinematics.model import HandModel
from mocap2joints.preprocess.frames import register_palm

__all__ = ["RomSelection", "rom_frames", "farthest_points", "split_held_out", "CAL_PALM"]

log = logging.getLogger("mocap2joints.calibration.fit")  # the messages of calibrate()

#: Palm registration of calibration frames onto the *nominal* palm markers: a subject's
#: palm markers sit mm away from them (size, placement) and are fitted, so only gross
#: failures (rms above 15 mm, a degenerate triangle) reject a frame.
CAL_PALM = PalmConfig(max_rms_mm=15.0)

@dataclass(frozen=True, eq=False)
class RomSelection:
    """The ROM frames the fit uses and those held out, with where each came from."""

    fit: np.ndarray  # (K, M, 3) registered markers [m]
    held: np.ndarray  # (H, M, 3)
    used_info: list  # [{"trial", "frame", "time_s"}]
    held_info: list


def rom_frames(model: HandModel, rom, ref_target: np.ndarray, config: CalibrationConfig,
                chain_of_marker: list) -> RomSelection:
    """Register ROM frames, keep the complete ones, pick diverse frames and held-out ones."""
    ms = model.markerset
    M = model.n_markers
    pool, info = [], []
    for ti, tr in enumerate(rom):
        reg = register_palm(tr, ms.palm, ms.offsets[ms.palm_indices], config=CAL_PALM,
                            weights=ms.weights[ms.palm_indices])
        X = reg.markers.positions
        ok = reg.ok & (np.isfinite(X[..., 0]).sum(1) >= max(len(ms.palm) + 1, int(0.8 * M)))
        idx = np.flatnonzero(ok)
        pool.append(X[idx])
        info += [{"trial": int(ti), "frame": int(i), "time_s": float(tr.time[i])} for i in idx]
    if not pool or not sum(len(p) for p in pool):
        if rom:
            log.warning("no usable frame in the ROM trials (palm not registrable or markers "
                        "missing): calibrating on the reference only")
        z = np.zeros((0, M, 3))
        return RomSelection(z, z, [], [])
    X = np.concatenate(pool)
    groups = [np.flatnonzero(np.array(chain_of_marker) == c)
              for c in dict.fromkeys(chain_of_marker) if c != "palm"]
    feats = [X[:, g].reshape(len(X), -1) for g in groups]
    starts = [np.nan_to_num(ref_target[g].ravel()) for g in groups]
    order = farthest_points(feats, starts, config.rom_frames + config.holdout_frames)
    fit_idx, held_idx = split_held_out(order, config.rom_frames, config.holdout_frames)
    return RomSelection(X[fit_idx], X[held_idx], [info[i] for i in fit_idx],
                         [info[i] for i in held_idx])


def split_held_out(order: np.ndarray, n_fit: int, n_held: int) -> tuple[np.ndarray, np.ndarray]:
    """Split a diversity order of frames into the fitted and the held-out ones.

    ``H = min(n_held, len(order) // 4)`` frames are held out (at most a quarter, so that
    a short trial keeps three quarters for the fit), spread over the whole order: every
    ``max(2, len(order) // H)``-th from the second on.  The fit takes the first
    ``n_fit`` of the others.

    Returns
    -------
    fit, held : int ndarray
        Frame indices (entries of ``order``), disjoint, each in ``order``'s order.
    """
    H = min(n_held, len(order) // 4)
    stride = max(2, len(order) // max(H, 1))
    held_pos = set(sorted(range(1, len(order), stride))[:H]) if H else set()
    fit = np.array([i for k, i in enumerate(order) if k not in held_pos][:n_fit], int)
    held = np.array([i for k, i in enumerate(order) if k in held_pos], int)
    return fit, held


def farthest_points(feats: list[np.ndarray], starts: list[np.ndarray], k: int) -> np.ndarray:
    """Greedy farthest-point order of the frames, taking turns between the chains.

    ``feats[c]`` (N, d_c) are chain ``c``'s registered markers in every frame and
    ``starts[c]`` its reference; NaN coordinates are ignored.  In turn, each chain picks
    the frame whose markers of that chain are farthest from the reference and from every
    frame picked so far (by any chain), so that every chain's own motion is sampled along
    its arcs: a chain's lengths and joint centres are determined only by the frames in
    which that chain moves, and one order over all markers favours the chain with the
    largest excursions (the thumb circle).  A chain that no longer moves (every
    remaining distance zero) gives up its turn.
    """
    N = len(feats[0]) if feats else 0
    valid = [np.isfinite(f) for f in feats]
    F = [np.nan_to_num(f) for f in feats]
    d = np.array([np.sqrt(np.sum(v * (f - s0) ** 2, axis=1))
                  for f, v, s0 in zip(F, valid, starts, strict=True)]).reshape(len(F), N)
    out: list[int] = []
    c = 0
    while len(out) < min(k, N) and len(F):
        if not np.any(d > 1e-12):
            break
        if d[c].max() <= 1e-12:
            c = (c + 1) % len(F)
            continue
        i = int(np.argmax(d[c]))
        out.append(i)
        for j, (f, v) in enumerate(zip(F, valid, strict=True)):
            d[j] = np.minimum(d[j], np.sqrt(np.sum(v * v[i] * (f - f[i]) ** 2, axis=1)))
        d[:, out] = -1.0
        c = (c + 1) % len(F)
    return np.array(out, int)
