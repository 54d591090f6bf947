"""Zero-lag, NaN-aware low-pass filters for marker trajectories.

Two filters, both without delay:

* :func:`moving_average` -- the centred moving average of the paper.  At sample
  ``i`` it outputs the mean of the *measured* samples in ``[i - h, i + h]``
  (``window = 2 h + 1``).  Its gain at frequency ``f`` is
  ``|sin(pi f N / fs) / (N sin(pi f / fs))|`` and its phase is 0 (symmetric kernel).
* :func:`butterworth` -- a Butterworth low-pass run forwards then backwards
  (:func:`scipy.signal.sosfiltfilt`): phase 0, gain ``|H(f)|^2``.

Missing data is never invented: wherever the input sample is ``NaN`` the output is
``NaN``, and a measured sample whose window holds too few measured samples is
``NaN`` too.  A trailing (causal) average would delay the signal by ``h`` samples;
neither filter here does.

Filter kinds are a registry, :data:`FILTERS` (name -> :class:`FilterKind`): the
``kind`` of :class:`~mocap2joints.config.FilterConfig`, the command line's
``--filter`` choices, :func:`smooth` and :func:`chunk_margin` all read it, so a new
filter is one :func:`register_filter` call.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from mocap2joints.config import FilterConfig
from mocap2joints.errors import ConfigError
from mocap2joints.preprocess.gaps import find_runs
from mocap2joints.trajectories import MarkerTrajectories

__all__ = ["moving_average", "butterworth", "smooth", "chunk_margin", "unfiltered_segments",
           "FILTERS", "FilterKind", "register_filter"]

log = logging.getLogger(__name__)


def _as_columns(x: np.ndarray, axis: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """Move ``axis`` first and flatten the rest: (T, K) float64 and the moved shape."""
    a = np.moveaxis(np.asarray(x, dtype=np.float64), axis, 0)
    return a.reshape(a.shape[0], int(np.prod(a.shape[1:], dtype=int))), a.shape


def moving_average(
    x: np.ndarray,
    /,
    *,
    window: int,
    axis: int = 0,
    edge: Literal["shrink", "nan"] = "shrink",
    min_fraction: float = 0.5,
) -> np.ndarray:
    """Centred (zero-lag), NaN-aware moving average.

    Parameters
    ----------
    x : ndarray, shape (..., T, ...)
        Signal; ``NaN`` = missing.
    window : int
        Window length ``N = 2 h + 1`` [samples], odd and >= 1.
    axis : int
        Time axis.
    edge : {"shrink", "nan"}
        ``"shrink"``: at sample ``i`` the half-width is ``min(h, i, T - 1 - i)``, so
        the window shrinks symmetrically near the ends and stays centred (no lag;
        linear signals are reproduced exactly).  ``"nan"``: output ``NaN`` where the
        full window does not fit.
    min_fraction : float
        The output is ``NaN`` where fewer than ``min_fraction`` times the (possibly
        shrunk) window length of samples are measured.

    Returns
    -------
    ndarray, same shape as ``x``, float64
        Mean of the measured samples in each window; ``NaN`` where the input is
        ``NaN`` or too little of the window is measured.

    Notes
    -----
    Computed from cumulative sums in O(T) per column, in exact integer arithmetic:
    samples are rounded to multiples of ``2**-40`` (about 1e-12 of the unit: 1 pm for
    metres) and summed as int64, so every window sum is exact -- no cancellation
    however long the recording, and the output at a sample depends only on the
    samples in its window (filtering a block with :func:`chunk_margin` of context
    gives bit for bit the output of filtering the whole recording).  Signals with
    ``|x| * window >= 2**22`` (4e6 units) fall back to floating-point sums.

    Next to a gap the window is one-sided (only measured samples are averaged), so
    a sloped signal is biased there by up to about ``h / 2`` samples of its slope;
    fill short gaps first (:func:`mocap2joints.preprocess.gaps.fill_gaps`) to avoid this.
    """
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)):
        raise ConfigError(f"moving-average window must be an odd integer, got {window!r}")
    if window < 1 or window % 2 == 0:
        raise ConfigError(f"moving-average window must be a positive odd number of samples, "
                          f"got {window}; use {max(1, window + 1 - window % 2)}")
    if edge not in ("shrink", "nan"):
        raise ConfigError(f"edge must be 'shrink' or 'nan', got {edge!r}")
    if not 0 < min_fraction <= 1:
        raise ConfigError(f"min_fraction must be in (0, 1], got {min_fraction}")
    a, moved = _as_columns(x, axis)
    n_t = a.shape[0]
    if n_t == 0 or a.shape[1] == 0:
        return np.moveaxis(a.reshape(moved), 0, axis).copy()
    h = int(window) // 2
    # Work on contiguous time series (K, T), a few columns at a time (each block copied
    # in and written back: no full-size transposed copy of the input).
    out = np.empty(a.shape)
    block = max(1, _BLOCK_VALUES // max(n_t, 1))
    for j in range(0, a.shape[1], block):
        cols = np.ascontiguousarray(a[:, j:j + block].T)
        out[:, j:j + block] = _moving_average_rows(cols, h, edge, min_fraction).T
    return np.moveaxis(out.reshape(moved), 0, axis)


_BLOCK_VALUES = 1 << 19  # columns are processed in blocks of about this many samples


_QUANT = 2.0**40  # moving-average samples are summed as integer multiples of 1 / _QUANT


def _moving_average_rows(a: np.ndarray, h: int, edge: str, min_fraction: float) -> np.ndarray:
    """NaN-aware centred moving average along axis 1 of ``a`` (K, T), half-width h.

    The window sums and counts are differences of cumulative sums, written straight
    into the output arrays (few full-size temporaries: each costs its page faults).
    """
    k, n_t = a.shape
    valid = np.isfinite(a)
    zeroed = np.where(valid, a, 0.0)
    exact = np.abs(zeroed).max(initial=0.0) * (2 * h + 1) < 2.0**62 / _QUANT
    if exact:  # exact integer window sums (see moving_average)
        zeroed *= _QUANT
        cs = np.empty((k, n_t + 1), dtype=np.int64)
        cs[:, 0] = 0
        np.cumsum(np.rint(zeroed, out=zeroed).astype(np.int64), axis=1, out=cs[:, 1:])
        offset = np.zeros((k, 1))
    else:  # huge values: float sums around each column's mean
        count = valid.sum(axis=1)
        offset = np.divide(zeroed.sum(axis=1), count, out=np.zeros(k),
                           where=count > 0)[:, None]
        cs = np.zeros((k, n_t + 1))
        np.cumsum(np.where(valid, a - offset, 0.0), axis=1, out=cs[:, 1:])
    del zeroed
    cn = np.empty((k, n_t + 1), dtype=np.int64)
    cn[:, 0] = 0
    np.cumsum(valid, axis=1, out=cn[:, 1:])

    total = np.zeros((k, n_t), dtype=cs.dtype)
    n = np.zeros((k, n_t), dtype=np.int64)
    need = np.full(n_t, min_fraction * (2 * h + 1))
    fits = np.zeros(n_t, dtype=bool)
    if n_t > 2 * h:  # full windows: plain slices
        np.subtract(cs[:, 2 * h + 1:], cs[:, :n_t - 2 * h], out=total[:, h:n_t - h])
        np.subtract(cn[:, 2 * h + 1:], cn[:, :n_t - 2 * h], out=n[:, h:n_t - h])
        fits[h:n_t - h] = True
    if edge == "shrink":  # near the ends: symmetric half-width min(h, i, T - 1 - i)
        i = np.flatnonzero(~fits)
        half = np.minimum(i, n_t - 1 - i)
        total[:, i] = cs[:, i + half + 1] - cs[:, i - half]
        n[:, i] = cn[:, i + half + 1] - cn[:, i - half]
        need[i] = min_fraction * (2 * half + 1)
        fits[i] = True
    del cs, cn
    # measured, inside a window that fits, enough of it measured (n > 0 as well)
    ok = n >= np.maximum(need - 1e-9, 1.0)[None, :]  # counts are whole numbers
    ok &= valid
    ok &= fits[None, :]
    out = np.full((k, n_t), np.nan)
    np.divide(total, n, out=out, where=ok)
    if exact:
        out *= 1.0 / _QUANT  # a power of two: exact
    else:
        out += offset  # NaN stays NaN
    return out


def _butter_sos(rate_hz: float, cutoff_hz: float, order: int) -> np.ndarray:
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"sampling rate must be > 0, got {rate_hz}")
    if not 0 < cutoff_hz < rate_hz / 2:
        raise ConfigError(f"Butterworth cutoff_hz must be in (0, {rate_hz / 2:g}) "
                          f"(below Nyquist at {rate_hz:g} Hz), got {cutoff_hz}")
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise ConfigError(f"Butterworth order must be a positive integer, got {order!r}")
    from scipy import signal  # scipy.signal loads in ~0.7 s: only for Butterworth

    return signal.butter(int(order), cutoff_hz, btype="low", fs=rate_hz, output="sos")


def _padlen(sos: np.ndarray) -> int:
    """Default padding of :func:`scipy.signal.sosfiltfilt` [samples]."""
    ntaps = 2 * len(sos) + 1
    ntaps -= min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * ntaps


def _butterworth(a: np.ndarray, sos: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Filter columns of ``a`` (T, K) per measured segment; also count short segments."""
    from scipy.signal import sosfiltfilt

    pad = _padlen(sos)
    out = a.copy()
    valid = np.isfinite(a)
    whole = valid.all(axis=0)
    if a.shape[0] > pad and whole.any():
        out[:, whole] = sosfiltfilt(sos, a[:, whole], axis=0)
    n_short = 0
    samples_short = 0
    partial = np.flatnonzero(~whole | (a.shape[0] <= pad))
    # Columns sharing a missing-data pattern (the x, y, z of one marker) are
    # filtered together, segment by segment.
    groups: dict[bytes, list[int]] = {}
    for c in partial:
        groups.setdefault(np.packbits(valid[:, c]).tobytes(), []).append(int(c))
    for cols in groups.values():
        _, start, stop = find_runs(valid[:, cols[:1]])
        for s, e in zip(start, stop, strict=True):
            if e - s > pad:
                out[s:e, cols] = sosfiltfilt(sos, a[s:e, cols], axis=0)
            else:
                n_short += len(cols)
                samples_short += int(e - s) * len(cols)
    return out, n_short, samples_short


def butterworth(
    x: np.ndarray,
    /,
    *,
    rate_hz: float,
    cutoff_hz: float,
    order: int = 4,
    axis: int = 0,
) -> np.ndarray:
    """Zero-phase (forward-backward) Butterworth low-pass, NaN-aware.

    Parameters
    ----------
    x : ndarray, shape (..., T, ...)
        Signal; ``NaN`` = missing.
    rate_hz : float
        Sampling rate [Hz].
    cutoff_hz : float
        Cut-off of the single-pass filter [Hz] (-3 dB; the forward-backward pass
        squares the gain, so the overall gain there is -6 dB).
    order : int
        Order of the single-pass filter.
    axis : int
        Time axis.

    Returns
    -------
    ndarray, same shape as ``x``, float64
        Each contiguous run of measured samples is filtered on its own with
        :func:`scipy.signal.sosfiltfilt` (default odd-extension padding).  Runs not
        longer than that padding (``3 * (2 * n_sections + 1)`` samples, 27 for order
        4) are returned unfiltered (logged).  ``NaN`` stays ``NaN``.
    """
    sos = _butter_sos(rate_hz, cutoff_hz, order)
    a, moved = _as_columns(x, axis)
    out, n_short, samples_short = _butterworth(a, sos)
    if n_short:
        log.info("butterworth: %d measured segments (%d samples) shorter than the padding "
                 "(%d samples) left unfiltered", n_short, samples_short, _padlen(sos))
    return np.moveaxis(out.reshape(moved), 0, axis)


#: A filter implementation: ``fn(positions, *, rate_hz, config) -> (positions, meta)``,
#: positions (T, M, 3) [m] with ``NaN`` = missing; ``meta`` describes the filter
#: (written to ``meta["filter"]`` after ``"kind"``).  Returning the input array itself
#: means "unchanged".
FilterFn = Callable[..., tuple[np.ndarray, dict[str, Any]]]


@dataclass(frozen=True)
class FilterKind:
    """One registered filter kind (see :func:`register_filter`).

    Attributes
    ----------
    fn : callable
        ``fn(positions, *, rate_hz, config) -> (positions, meta)``.
    margin : callable
        ``margin(config, rate_hz) -> int``: context [samples] each side of a block of
        frames so that filtering block + margins gives, inside the block, the output of
        filtering the whole recording (see :func:`chunk_margin`).
    whole_meta : callable or None
        ``whole_meta(valid, *, rate_hz, config) -> dict``: the entries of ``meta``
        that count over the whole recording (``valid``: (T, M) bool, the measured
        input samples), which a block-wise run (:mod:`mocap2joints.pipeline`) takes
        from here instead of from its first block; ``None``: none.
    """

    fn: FilterFn
    margin: Callable[[FilterConfig, float], int]
    whole_meta: Callable[..., dict[str, Any]] | None = None


#: The filter kinds by name: ``FilterConfig.kind``, ``--filter``, :func:`smooth` and
#: :func:`chunk_margin` are built from it.
FILTERS: dict[str, FilterKind] = {}


def register_filter(name: str, fn: FilterFn,
                    margin: int | Callable[[FilterConfig, float], int], *,
                    whole_meta: Callable[..., dict[str, Any]] | None = None) -> None:
    """Register a filter kind under ``name``.

    Parameters
    ----------
    name : str
        The ``kind`` of :class:`~mocap2joints.config.FilterConfig` (and ``--filter``
        choice of commands whose parser is built afterwards).
    fn : callable
        ``fn(positions, *, rate_hz, config) -> (positions, meta)``: positions
        (T, M, 3) [m], ``NaN`` = missing (it must stay ``NaN``: data is never
        invented); ``meta`` a JSON-serialisable dict describing the filter, stored in
        ``meta["filter"]`` with ``"kind": name`` first.
    margin : int or callable
        Context [samples] the filter needs each side of a block of frames (the
        half-length of a finite kernel), or ``margin(config, rate_hz) -> int``.
    whole_meta : callable, optional
        See :attr:`FilterKind.whole_meta` (Butterworth: the unfiltered short runs).

    Raises
    ------
    ConfigError
        If ``name`` is not a non-empty identifier-like string or is already registered.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ConfigError(f"filter name must be an identifier-like string, got {name!r}")
    if name in FILTERS:
        raise ConfigError(f"filter {name!r} is already registered "
                          f"(registered: {', '.join(FILTERS)})")
    if not callable(fn):
        raise ConfigError(f"filter {name!r}: fn must be callable, got {fn!r}")
    if callable(margin):
        get_margin = margin
    elif isinstance(margin, (int, np.integer)) and not isinstance(margin, bool) and margin >= 0:
        def get_margin(config: FilterConfig, rate_hz: float, _m: int = int(margin)) -> int:
            return _m
    else:
        raise ConfigError(f"filter {name!r}: margin must be a sample count >= 0 or a "
                          f"callable, got {margin!r}")
    FILTERS[name] = FilterKind(fn=fn, margin=get_margin, whole_meta=whole_meta)


def smooth(traj: MarkerTrajectories, /, *, config: FilterConfig) -> MarkerTrajectories:
    """Apply the configured zero-lag filter to marker positions.

    Parameters
    ----------
    traj : MarkerTrajectories
        Positions (T, M, 3) [m]; ``NaN`` = missing.
    config : FilterConfig
        ``kind`` names an entry of :data:`FILTERS`: ``"moving_average"`` (window
        ``config.window_for(rate_hz)`` samples, ``edge``, ``min_fraction``),
        ``"butterworth"`` (``cutoff_hz``, ``order``), ``"none"`` (identity) or one
        added with :func:`register_filter`.

    Returns
    -------
    MarkerTrajectories
        A copy with filtered positions; ``meta["filter"]`` describes the filter.
        Samples that became missing (window too empty) lose their ``filled`` flag.
    """
    pos, info = _lookup(config.kind).fn(traj.positions, rate_hz=traj.rate_hz, config=config)
    meta = dict(traj.meta)
    meta["filter"] = {"kind": config.kind, **info}
    if pos is traj.positions:  # unchanged (e.g. "none")
        return traj.replace(meta=meta)
    missing = np.isnan(pos[:, :, 0])
    return traj.replace(positions=pos, filled=traj.filled & ~missing, meta=meta)


def _lookup(kind: str) -> FilterKind:
    try:
        return FILTERS[kind]
    except KeyError:
        raise ConfigError(f"unknown filter kind {kind!r} (valid: {', '.join(FILTERS)})") from None


def _smooth_none(positions: np.ndarray, *, rate_hz: float,
                 config: FilterConfig) -> tuple[np.ndarray, dict[str, Any]]:
    return positions, {}


def _smooth_moving_average(positions: np.ndarray, *, rate_hz: float,
                           config: FilterConfig) -> tuple[np.ndarray, dict[str, Any]]:
    w = config.window_for(rate_hz)
    pos = moving_average(positions, window=w, axis=0, edge=config.edge,
                         min_fraction=config.min_fraction)
    return pos, {
        "window_samples": int(w),
        "window_s": w / rate_hz,
        "edge": config.edge,
        "min_fraction": config.min_fraction,
        "zero_lag": True,
    }


def _smooth_butterworth(positions: np.ndarray, *, rate_hz: float,
                        config: FilterConfig) -> tuple[np.ndarray, dict[str, Any]]:
    sos = _butter_sos(rate_hz, config.cutoff_hz, config.order)
    a, moved = _as_columns(positions, 0)
    out, n_short, samples_short = _butterworth(a, sos)
    return out.reshape(moved), {
        "cutoff_hz": config.cutoff_hz,
        "order": config.order,
        "zero_lag": True,
        "padlen_samples": _padlen(sos),
        "short_segments_unfiltered": n_short // 3,
        "samples_unfiltered": samples_short // 3,
    }


#: Butterworth chunk margin: the boundary transient decays below this fraction.
TRANSIENT_TOL = 1e-12


def chunk_margin(config: FilterConfig, rate_hz: float) -> int:
    """Context [samples] each side of a block of frames for block-wise :func:`smooth`.

    Filtering block + margins gives, inside the block, the output of filtering the
    whole recording.  The margin is the registered one of ``config.kind``
    (:data:`FILTERS`); for the built-in kinds:

    * ``"none"``: 0.
    * ``"moving_average"``: the half window ``h`` -- every window inside the block
      then lies in block + margins, so the output is the same up to rounding (the
      cumulative sums start at the block, not at the recording).
    * ``"butterworth"``: :func:`scipy.signal.sosfiltfilt` is an IIR filter, so the
      artificial ends of a block (odd-extension padding and initial state) leave a
      transient that decays like ``|p|^n`` with the slowest pole ``p``.  The margin
      is the padding plus ``ceil(ln(1e-12) / ln |p|)`` samples, after which that
      transient is below 1e-12 of the signal (e.g. 4th order, 6 Hz at 480 Hz:
      27 + ~1100 samples).

    Parameters
    ----------
    config : FilterConfig
        The filter.
    rate_hz : float
        Sampling rate [Hz].

    Returns
    -------
    int
        Margin [samples].
    """
    return int(_lookup(config.kind).margin(config, rate_hz))


def _margin_moving_average(config: FilterConfig, rate_hz: float) -> int:
    return int(config.window_for(rate_hz)) // 2


def _margin_butterworth(config: FilterConfig, rate_hz: float) -> int:
    sos = _butter_sos(rate_hz, config.cutoff_hz, config.order)
    from scipy.signal import sos2zpk

    _, poles, _ = sos2zpk(sos)
    r = float(np.max(np.abs(poles)))
    decay = int(np.ceil(np.log(TRANSIENT_TOL) / np.log(r))) if 0 < r < 1 else 0
    return _padlen(sos) + decay


def unfiltered_segments(valid: np.ndarray, /, *, rate_hz: float,
                        config: FilterConfig) -> tuple[int, int]:
    """Measured runs the Butterworth filter leaves unfiltered (no longer than its padding).

    Parameters
    ----------
    valid : ndarray of bool, shape (T, M)
        Measured samples of each marker (the filter's input is not NaN).
    rate_hz : float
        Sampling rate [Hz].
    config : FilterConfig
        A ``"butterworth"`` filter.

    Returns
    -------
    segments, samples : int
        Number of such runs over all markers and their samples -- what :func:`smooth`
        reports as ``short_segments_unfiltered`` and ``samples_unfiltered``.
    """
    pad = _padlen(_butter_sos(rate_hz, config.cutoff_hz, config.order))
    _, start, stop = find_runs(valid)
    short = stop - start <= pad
    return int(short.sum()), int((stop - start)[short].sum())


def _whole_meta_butterworth(valid: np.ndarray, *, rate_hz: float,
                            config: FilterConfig) -> dict[str, Any]:
    n_short, n_samples = unfiltered_segments(valid, rate_hz=rate_hz, config=config)
    return {"short_segments_unfiltered": n_short, "samples_unfiltered": n_samples}


register_filter("moving_average", _smooth_moving_average, _margin_moving_average)
register_filter("butterworth", _smooth_butterworth, _margin_butterworth,
                whole_meta=_whole_meta_butterworth)
register_filter("none", _smooth_none, 0)
