"""Capture artefacts of real hand recordings, injected with their truth (``realistic``).

What labs' exports hold (SPEC section 7) beyond noise, short gaps and one-sample
outliers (:func:`~mocap2joints.synth.trials.corrupt_markers`):

* **label swaps**: two markers of one finger, or of neighbouring fingers, exchange
  labels for :data:`SWAP_S` (0.2-2 s);
* **ghosts**: a marker displaced by :data:`GHOST_MM` (10-40 mm) for
  :data:`GHOST_FRAMES` (1-10) frames;
* **occlusion bursts** during the hold: a marker lost several times within
  :data:`BURST_S`, each time for 1-5 frames;
* **zero-filled samples**: lost samples written as an exact ``0,0,0`` triple (Vicon).

Every artefact is placed on finger markers only, never overlapping another on the
same marker, and recorded (frames, markers, magnitudes) for ``truth/trials.json``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

__all__ = ["SWAP_S", "GHOST_MM", "GHOST_FRAMES", "BURST_S", "chains_of", "inject_artefacts"]

SWAP_S = (0.2, 2.0)
GHOST_MM = (10.0, 40.0)
GHOST_FRAMES = (1, 10)
BURST_S = 0.3
ZERO_FRAMES = (1, 8)


def chains_of(markerset, /) -> np.ndarray:
    """Chain number of each marker (by link-name prefix, in marker-set order); -1 on the palm."""
    palm_link = markerset[markerset.palm[0]].link
    order: list[str] = []
    out = []
    for m in markerset.markers:
        if m.link == palm_link:
            out.append(-1)
            continue
        key = m.link.split("_", 1)[0]
        if key not in order:
            order.append(key)
        out.append(order.index(key))
    return np.array(out, dtype=np.int64)


class _Placer:
    """Random placement of artefacts that never overlap (nor touch) another on a marker."""

    def __init__(self, rng: np.random.Generator, n_markers: int, n_frames: int):
        self.rng = rng
        self.busy = np.zeros((n_markers, n_frames), bool)
        self.T = n_frames

    def place(self, markers, length: int, lo: int = 1, hi: int | None = None) -> int | None:
        """A free start frame for ``length`` frames of ``markers`` (``None``: none found)."""
        hi = self.T - 1 if hi is None else hi
        if hi - length < lo:
            return None
        for _ in range(50):
            s = int(self.rng.integers(lo, hi - length + 1))
            if all(_free(self.busy[m], s, s + length) for m in markers):
                return s
        return None

    def take(self, markers, s: int, length: int) -> None:
        """Mark frames ``s .. s + length - 1`` of ``markers`` busy."""
        self.busy[list(markers), s:s + length] = True

    def runs(self, finger: np.ndarray, most: int, length_of: Callable[[], int],
             lo: int = 1, hi: int | None = None) -> Iterator[tuple[int, int, int]]:
        """1 to ``most`` runs ``(marker, start, length)`` on one finger marker each, taken.

        The number of runs, each marker and then ``length_of()`` are drawn in this order;
        a run that finds no free place is dropped.
        """
        for _ in range(int(self.rng.integers(1, most + 1))):
            m = int(self.rng.choice(finger))
            length = length_of()
            s = self.place((m,), length, lo=lo, hi=hi)
            if s is None:
                continue
            self.take((m,), s, length)
            yield m, s, length

    def runs_within(self, finger: np.ndarray, most: int,
                    frames: tuple[int, int]) -> Iterator[tuple[int, int, int]]:
        """:meth:`runs` of ``frames[0]`` to ``frames[1]`` frames (inclusive, uniform)."""
        return self.runs(finger, most, lambda: int(self.rng.integers(frames[0], frames[1] + 1)))


def _free(busy: np.ndarray, s: int, e: int) -> bool:
    return not busy[max(s - 1, 0):e + 1].any()


def inject_artefacts(rng: np.random.Generator, pos: np.ndarray, names: tuple[str, ...],
                     chains: np.ndarray, *, rate_hz: float, hold: tuple[int, int]
                     ) -> dict[str, list[dict[str, Any]]]:
    """Add swaps, ghosts, occlusion bursts and zero-filled samples to ``pos`` in place.

    Parameters
    ----------
    pos : ndarray (T, M, 3)
        Measured positions [m] in S_MC (noise and gaps already added); modified.
    names : tuple of str
        Marker labels (M).
    chains : ndarray (M,) int
        :func:`chains_of` the marker set.
    rate_hz : float
        Sampling rate [Hz].
    hold : (int, int)
        First and last + 1 frame of the static hold (bursts go there).

    Returns
    -------
    dict
        ``swaps`` (``markers``, ``start_frame``, ``length_frames``), ``ghosts``
        (``marker``, ``start_frame``, ``length_frames``, ``displacement_mm``,
        ``magnitude_mm``), ``bursts`` (``marker``, ``gaps``: [start, length] pairs),
        ``zeros`` (``marker``, ``start_frame``, ``length_frames``).
    """
    T, M = pos.shape[:2]
    finger = np.flatnonzero(chains >= 0)
    placer = _Placer(rng, M, T)
    return {"swaps": _swaps(placer, pos, names, chains, finger, rate_hz),
            "ghosts": _ghosts(placer, pos, names, finger),
            "bursts": _bursts(placer, pos, names, finger, rate_hz, hold),
            "zeros": _zeros(placer, pos, names, finger)}


def _swaps(placer: _Placer, pos: np.ndarray, names: tuple[str, ...], chains: np.ndarray,
           finger: np.ndarray, rate_hz: float) -> list[dict[str, Any]]:
    """1-2 label swaps within a finger or between neighbouring fingers."""
    rng, T = placer.rng, pos.shape[0]
    out = []
    for _ in range(int(rng.integers(1, 3))):
        i = int(rng.choice(finger))
        same = [j for j in finger if chains[j] == chains[i] and j != i]
        near = [j for j in finger if abs(chains[j] - chains[i]) == 1]
        pool = same if (rng.random() < 0.5 and same) or not near else near
        j = int(rng.choice(pool))
        length = max(1, int(round(rng.uniform(*SWAP_S) * rate_hz)))
        length = min(length, T // 3)
        s = placer.place((i, j), length)
        if s is None:
            continue
        placer.take((i, j), s, length)
        pos[s:s + length, [i, j]] = pos[s:s + length, [j, i]]
        out.append({"markers": [names[i], names[j]], "start_frame": s,
                    "length_frames": length})
    return out


def _ghosts(placer: _Placer, pos: np.ndarray, names: tuple[str, ...],
            finger: np.ndarray) -> list[dict[str, Any]]:
    """1-3 multi-frame ghosts: a marker displaced by a constant vector."""
    rng = placer.rng
    out = []
    for m, s, length in placer.runs_within(finger, 3, GHOST_FRAMES):
        d = rng.standard_normal(3)
        d *= rng.uniform(*GHOST_MM) * 1e-3 / np.linalg.norm(d)
        pos[s:s + length, m] += d
        out.append({"marker": names[m], "start_frame": s, "length_frames": length,
                    "displacement_mm": [float(v * 1e3) for v in d],
                    "magnitude_mm": float(np.linalg.norm(d) * 1e3)})
    return out


def _bursts(placer: _Placer, pos: np.ndarray, names: tuple[str, ...], finger: np.ndarray,
            rate_hz: float, hold: tuple[int, int]) -> list[dict[str, Any]]:
    """1-2 occlusion bursts in the hold: short gaps repeated within :data:`BURST_S`."""
    rng = placer.rng
    out = []
    span = max(2, int(round(BURST_S * rate_hz)))
    for m, s, _span in placer.runs(finger, 2, lambda: span, lo=hold[0], hi=hold[1]):
        gaps = []
        f = s
        while f < s + span:
            length = int(rng.integers(1, 6))
            length = min(length, s + span - f)
            pos[f:f + length, m] = np.nan
            gaps.append([f, length])
            f += length + int(rng.integers(2, 8))
        out.append({"marker": names[m], "gaps": gaps})
    return out


def _zeros(placer: _Placer, pos: np.ndarray, names: tuple[str, ...],
           finger: np.ndarray) -> list[dict[str, Any]]:
    """1-3 runs of lost samples written as ``0,0,0``."""
    out = []
    for m, s, length in placer.runs_within(finger, 3, ZERO_FRAMES):
        pos[s:s + length, m] = 0.0
        out.append({"marker": names[m], "start_frame": s, "length_frames": length})
    return out
