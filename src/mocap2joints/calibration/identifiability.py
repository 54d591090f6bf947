"""Numerical identifiability of calibration parameters (greedy Gram-Schmidt in a fixed order)."""

from __future__ import annotations

import numpy as np

__all__ = ["IDENT_TOL", "identify", "priority"]

#: Relative residual norm (component of a Jacobian column orthogonal to the span of
#: the higher-priority identifiable columns, over its norm) at or below which a
#: parameter is not identifiable: per kind.  Angles and lengths: near-exact
#: dependence only.  Marker offsets: they must be clearly separable (a coordinate
#: with relative residual r is determined r times less precisely than a marker;
#: below 0.3 it would soak up the noise that otherwise averages into angles/lengths).
IDENT_TOL: dict[str, float] = {"offset_angle": 0.01, "length": 0.01, "base": 0.1,
                               "marker_offset": 0.3}


def identify(J: np.ndarray, order: list[int], names: list[str], tol: np.ndarray):
    """Greedy Gram-Schmidt in ``order``: (identifiable bool (P,), rel residual (P,), coupling)."""
    P = J.shape[1]
    ok = np.zeros(P, bool)
    rel = np.zeros(P)
    coupled: dict[int, list[str]] = {}
    Q = np.zeros((J.shape[0], 0))
    for j in order:
        c = J[:, j]
        nc = np.linalg.norm(c)
        if nc < 1e-12:
            coupled[j] = []
            continue
        r = c - Q @ (Q.T @ c)
        r -= Q @ (Q.T @ r)
        rel[j] = np.linalg.norm(r) / nc
        if rel[j] > tol[j]:
            ok[j] = True
            Q = np.column_stack([Q, r / np.linalg.norm(r)])
        else:
            acc = np.flatnonzero(ok)
            coef = np.linalg.lstsq(J[:, acc], c, rcond=None)[0]
            contrib = np.abs(coef) * np.linalg.norm(J[:, acc], axis=0)
            top = acc[np.argsort(-contrib)][: 3]
            coupled[j] = [names[k] for k in top if contrib[list(acc).index(k)] > 0.1 * nc]
    return ok, rel, coupled



def priority(geom) -> list[int]:
    """Identifiability pivot order: angles, lengths, bases, free along-bone, perp offsets."""
    n, nL, c0 = geom.n, geom.nL, geom.c0
    along = [c0 + c for c, (_, d) in enumerate(geom.coef_index) if d == 0]
    perp = [c0 + c for c, (_, d) in enumerate(geom.coef_index) if d != 0]
    return list(range(n)) + list(range(n, n + nL)) + list(range(n + nL, c0)) + along + perp
