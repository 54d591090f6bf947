"""The hand model drawn by the ``view`` page: bones, tips, markers at given angles."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

__all__ = ["forward", "skeleton"]


def skeleton(model):
    """Links to draw, tip points, bones and which DoFs each point depends on.

    Returns ``links`` (link names whose origins are points), ``tips`` (``(link, x)``:
    a point ``x`` [m] along the link's x axis, for leaf links carrying markers),
    ``bones`` (index pairs), ``point_dofs`` and ``marker_dofs`` (lists of DoF indices).
    """
    root = ET.fromstring(model.urdf_text.encode())
    parent: dict[str, tuple[str, str]] = {}
    for j in root.iter("joint"):
        p, c = j.find("parent"), j.find("child")
        if p is not None and c is not None:
            parent[c.get("link", "")] = (p.get("link", ""), j.get("name", ""))
    names = [ln.get("name", "") for ln in root.iter("link")]
    dof_index = {d: i for i, d in enumerate(model.dof_names)}

    def dofs_of(link: str) -> list[int]:
        out = []
        while link in parent:
            link, joint = parent[link]
            if joint in dof_index:
                out.append(dof_index[joint])
        return out

    links = list(names)
    index = {n: i for i, n in enumerate(links)}
    bones = [(index[p], index[c]) for c, (p, _j) in parent.items() if p in index and c in index]
    children = {p for p, _j in parent.values()}
    tips = []
    for spec in model.markerset.markers:
        if spec.link not in children:
            x = float(spec.offset[0])
            prev = next((i for i, (ln, _x) in enumerate(tips) if ln == spec.link), None)
            if prev is None:
                tips.append((spec.link, x))
            elif x > tips[prev][1]:
                tips[prev] = (spec.link, x)
    tips = [(ln, x) for ln, x in tips if x > 0 and ln in index]
    for k, (ln, _x) in enumerate(tips):
        bones.append((index[ln], len(links) + k))
    point_dofs = [dofs_of(n) for n in links] + [dofs_of(ln) for ln, _x in tips]
    marker_dofs = [dofs_of(s.link) for s in model.markerset.markers]
    return links, tips, bones, point_dofs, marker_dofs


def forward(model, Q: np.ndarray, links, tips, point_dofs, marker_dofs):
    """Model markers (F, M, 3) and skeleton points (F, P, 3) in the model root frame [m].

    Undetermined DoFs (NaN) are evaluated at 0 only to run the kinematics; every point
    that depends on one is then set to NaN (not drawn), so nothing is invented.
    """
    F = Q.shape[0]
    P = len(links) + len(tips)
    markers = np.full((F, model.n_markers, 3), np.nan)
    points = np.full((F, P, 3), np.nan)
    bad = ~np.isfinite(Q)
    specs = model.markerset.markers
    m_link = [s.link for s in specs]
    m_off = np.array([s.offset for s in specs], float).reshape(-1, 3)
    for k in range(F):
        tf = model.link_transforms(np.where(bad[k], 0.0, Q[k]))
        # a marker is its link's frame plus its offset in that frame
        R = np.stack([tf[ln][:3, :3] for ln in m_link])
        markers[k] = np.einsum("mij,mj->mi", R, m_off) + np.stack([tf[ln][:3, 3] for ln in m_link])
        for i, ln in enumerate(links):
            if ln in tf:
                points[k, i] = tf[ln][:3, 3]
        for j, (ln, x) in enumerate(tips):
            T = tf[ln]
            points[k, len(links) + j] = T[:3, 3] + x * T[:3, 0]
        if bad[k].any():
            nan_dofs = set(np.flatnonzero(bad[k]).tolist())
            for i, deps in enumerate(point_dofs):
                if nan_dofs.intersection(deps):
                    points[k, i] = np.nan
            for m, deps in enumerate(marker_dofs):
                if nan_dofs.intersection(deps):
                    markers[k, m] = np.nan
    return markers, points
