"""The joint limits (box constraints) in the compiled LM steps.

Every LM of the kernel (the whole tree in :mod:`mocap2joints.ik._kernel`, the joint palm
in :mod:`mocap2joints.ik._palm`) keeps the joint angles inside their limits
``lo <= q <= hi`` [rad] by an active set: a joint on a bound whose gradient points
outwards is held at the start of a step, a joint whose step would leave the box is
moved exactly onto the bound and held while the others are solved again, and the trial
angle of a held, moved joint is the bound itself (not ``q + d`` rounded).  These are
the three scalar tests, shared so that every solver decides them alike.
"""

from __future__ import annotations

from numba import njit

__all__ = ["BOUND_EPS", "held_at_bound", "clamp_to_box", "onto_box"]

BOUND_EPS = 1e-12  # a joint this close to a bound [rad] is on it


@njit(cache=True, inline="always")
def held_at_bound(x, lo, hi, gx):
    """Whether a joint is held at the start of a step: on a bound, the gradient outwards.

    Parameters
    ----------
    x, lo, hi, gx : float
        The joint angle, its limits [rad] and its gradient component (the step goes
        along ``-gx``).

    Returns
    -------
    bool
        ``x`` within ``BOUND_EPS`` of ``lo`` with ``gx > 0``, or of ``hi`` with ``gx < 0``.
    """
    return (x - lo <= BOUND_EPS and gx > 0.0) or (hi - x <= BOUND_EPS and gx < 0.0)


@njit(cache=True, inline="always")
def clamp_to_box(x, d, lo, hi):
    """The step ``d`` from ``x`` cut at the box, and whether it was cut.

    Parameters
    ----------
    x, d, lo, hi : float
        The joint angle, its step and its limits [rad].

    Returns
    -------
    d : float
        ``hi - x`` if ``x + d > hi``, ``lo - x`` if ``x + d < lo``, else ``d``.
    clamped : bool
        The step was cut (the joint then goes onto the bound and is held).
    """
    if x + d > hi:
        return hi - x, True
    if x + d < lo:
        return lo - x, True
    return d, False


@njit(cache=True, inline="always")
def onto_box(x, d, held, lo, hi):
    """The trial angle after the step ``d`` from ``x``, inside the box.

    Parameters
    ----------
    x, d, lo, hi : float
        As in :func:`clamp_to_box`.
    held : bool
        The joint is held (then a nonzero ``d`` was a clamped move onto a bound).

    Returns
    -------
    float
        ``x + d`` limited to ``[lo, hi]``; exactly the bound for a clamped move.
    """
    xt = x + d
    if held and d != 0.0:  # clamped onto a bound: exactly there
        xt = hi if d > 0.0 else lo
    return min(max(xt, lo), hi)
