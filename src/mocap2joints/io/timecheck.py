"""Cross-checks of a recording's time column against its stated sampling rate.

A TRC whose ``DataRate`` says 480 while its ``Time`` column advances at 48 Hz was
processed at 480 Hz (filter windows and gap lengths ten times too short, angles off
by up to 42 deg); a deleted row, a time gap or ``Time = inf`` were accepted.  The
readers call :func:`check_time_matches_rate` whenever a file states both a rate and
times, and :func:`check_plausible_rate` bounds every rate.

Tolerances: each step ``t[i+1] - t[i]`` must be within 25 % of ``1 / rate`` (a
dropped frame doubles it, a 10x wrong rate is far outside) and the median step
within 1 %, both widened by the rounding of the written times (half a unit of their
last decimal, estimated from the values, per time).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mocap2joints.errors import FileFormatError

__all__ = ["MIN_RATE_HZ", "MAX_RATE_HZ", "check_plausible_rate", "check_time_matches_rate"]

#: Plausible sampling rates of a motion-capture recording [Hz].
MIN_RATE_HZ, MAX_RATE_HZ = 1e-3, 1e6
STEP_TOL, MEDIAN_TOL = 0.25, 0.01


def check_plausible_rate(rate: float, *, path: str | Path, what: str = "sampling rate",
                         line: int | None = None, column: int | None = None) -> None:
    """Refuse a rate outside [:data:`MIN_RATE_HZ`, :data:`MAX_RATE_HZ`] Hz."""
    if not (np.isfinite(rate) and MIN_RATE_HZ <= rate <= MAX_RATE_HZ):
        raise FileFormatError(f"{what} {rate:g} Hz is not a plausible capture rate "
                              f"({MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz)", path=path, line=line,
                              column=column)


def _rounding(t: np.ndarray) -> float:
    """Half a unit of the last written decimal of the times (at most 9 decimals)."""
    sample = t[:: max(1, len(t) // 500)][:500]
    sample = sample[np.isfinite(sample)]
    for d in range(10):
        scaled = sample * 10.0**d
        if np.all(np.abs(scaled - np.round(scaled)) <= 1e-6 * np.maximum(1.0, np.abs(scaled))):
            return 0.5 * 10.0 ** (-d)
    return 0.5e-9


def check_time_matches_rate(path: str | Path, t: np.ndarray, rate: float, body, *,
                            column: int, what_time: str = "Time",
                            what_rate: str = "DataRate") -> None:
    """Raise when the times ``t`` of ``body``'s rows disagree with ``rate`` [Hz].

    Parameters
    ----------
    path : path
        The file (for the message).
    t : ndarray (T,)
        Times [s], already checked to increase.
    rate : float
        The rate the file states [Hz].
    body : NumericBody
        The parsed rows (``line_of(i)`` gives the file line of row ``i``).
    column : int
        1-based column of the times.
    what_time, what_rate : str
        Names of the time column and the rate field in the file.

    Raises
    ------
    FileFormatError
        A non-finite time, a step off ``1 / rate`` (a gap, a deleted or duplicated
        row) or a median step that contradicts the rate, naming the line.
    """
    t = np.asarray(t, float)
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        i = int(bad[0])
        raise FileFormatError(f"{what_time} is {t[i]} (not a finite number of seconds)",
                              path=path, line=body.line_of(i), column=column)
    if len(t) < 2:
        return
    dt = np.diff(t)
    expected = 1.0 / rate
    slack = 2 * _rounding(t)
    med = float(np.median(dt))
    if abs(med - expected) > MEDIAN_TOL * expected + slack:
        raise FileFormatError(f"{what_rate} says {rate:g} Hz but the {what_time} column "
                              f"advances by {med:.6g} s per row ({1 / med:.6g} Hz); fix "
                              f"{what_rate} or the times", path=path, line=body.line_of(1),
                              column=column)
    off = np.flatnonzero(np.abs(dt - expected) > STEP_TOL * expected + slack)
    if off.size:
        i = int(off[0]) + 1
        step = float(dt[i - 1])
        what = (f"a gap of {step * rate - 1:.3g} frames (a deleted row?)" if step > expected
                else "a step shorter than one frame (a duplicated row?)")
        raise FileFormatError(f"{what_time} goes from {t[i - 1]:.9g} to {t[i]:.9g} s: {what} "
                              f"at {what_rate} {rate:g} Hz; the file must hold every frame "
                              "(missing samples as empty cells)", path=path,
                              line=body.line_of(i), column=column)
