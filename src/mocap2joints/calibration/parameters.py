"""The fitted subject parameters as named records: names, bound flags, the table.

What ``calibration.json`` and the printed summary say of each shared parameter (its
name, kind, prior, value, sd and bound flags), the chains' labels, and the check
that warns of a flexed reference pose.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from mocap2joints.calibration.bundle import Geometry
from mocap2joints.kinematics.model import HandModel
from mocap2joints.kinematics.parametric import ParametricView

__all__ = ["NEAR_BOUND_DEG", "shared_names", "bound_flag", "param_table", "chain_labels",
           "flexion_dofs", "check_flexed"]

log = logging.getLogger("mocap2joints.calibration.fit")  # the messages of calibrate()

#: An angle within this of a joint limit [deg] (or within 2 sd) is flagged.
NEAR_BOUND_DEG = 2.0


def shared_names(model: HandModel, geom: Geometry) -> tuple[list[str], list[str], list[dict]]:
    """Name, kind and descriptive fields of every shared parameter, in the fit's order."""
    v = geom.view
    names, kinds, extra = [], [], []
    for k, j in enumerate(v.len_joint):
        names.append(f"{j}.length")
        kinds.append("length")
        extra.append({"joint": j, "segment": v.len_segment[k]})
    for j in v.base_joint:
        for a in "xyz":
            names.append(f"{j}.base.{a}")
            kinds.append("base")
            extra.append({"joint": j, "axis": a})
    for c, (m, d) in enumerate(v.coef_index):
        label = v.coef_label[c]
        tied = d == 0 and geom.tie[m] >= 0
        names.append(label)
        kinds.append("marker_offset")
        e: dict[str, Any] = {"marker": model.marker_names[m],
                             "direction": "along" if d == 0 else "perp"}
        if tied:
            e.update(tied_to=f"{v.len_joint[geom.tie[m]]}.length",
                     fraction=float(geom.frac[m]),
                     note="value = fraction x length + placement error; prior, sd and "
                          "bound flags are of the placement error")
        extra.append(e)
    for m in geom.palm_idx:
        for a in "xyz":
            names.append(f"{model.marker_names[m]}.{a}")
            kinds.append("marker_offset")
            extra.append({"marker": model.marker_names[m], "direction": a, "palm": True})
    return names, kinds, extra


def bound_flag(value, lo, hi, sd, near) -> str | None:
    """``"lower"``/``"upper"`` near a bound (within ``max(near, 2 sd)``), ``"at ..."`` on it."""
    tol = max(near, 2 * sd)
    if np.isfinite(lo) and value - lo <= tol:
        return "lower" if value - lo > 1e-9 * max(1.0, abs(lo)) + 1e-12 else "at lower"
    if np.isfinite(hi) and hi - value <= tol:
        return "upper" if hi - value > 1e-9 * max(1.0, abs(hi)) + 1e-12 else "at upper"
    return None


def param_table(model, geom, s, sd_post, mu_s, sd_s, lo_s, hi_s, enabled, q_ref, q_sd, mu_ref,
                sd_ref, config) -> list[dict[str, Any]]:
    """One record per reference angle and shared parameter: prior, value, sd, bound flags."""
    names, kinds, extra = shared_names(model, geom)
    flags = {"length": "fit_lengths", "base": "fit_lengths", "marker_offset": "fit_markers"}
    out: list[dict[str, Any]] = []
    L = s[:geom.nL]
    near_rad = np.deg2rad(NEAR_BOUND_DEG)
    for i, lo, hi, mu, sd, q, qs in zip(range(model.n_dof), model.lower, model.upper, mu_ref,
                                         sd_ref, q_ref, q_sd, strict=True):
        share = float(np.clip(1 - (qs / sd) ** 2, 0, 1))
        out.append({"name": model.dof_names[i], "kind": "offset_angle", "unit": "rad",
                    "prior": {"mean": float(mu), "sd": float(sd), "reference": config.reference},
                    "nominal": float(mu), "fitted": float(q), "sd": float(qs),
                    "data_share": share, "identifiable": share >= 0.5, "fixed": False,
                    "bound": bound_flag(q, lo, hi, qs, near_rad),
                    "limits": [float(lo), float(hi)],
                    "reason": "" if share >= 0.5 else "weakly determined: near its prior"})
    for j, name in enumerate(names):
        kind = kinds[j]
        value = float(s[j])
        e = extra[j]
        if "tied_to" in e:
            m = model.marker_names.index(e["marker"])
            value_full = float(geom.frac[m] * L[geom.tie[m]] + s[j])
            e = {**e, "placement_error": value}
        else:
            value_full = value
        share = float(np.clip(1 - (sd_post[j] / sd_s[j]) ** 2, 0, 1)) if enabled[j] else 0.0
        scale_near = 0.0 if kind != "length" else 0.01 * abs(mu_s[j])
        d: dict[str, Any] = {
            "name": name, "kind": kind, "unit": "m",
            "prior": {"mean": float(mu_s[j]), "sd": float(sd_s[j])},
            "nominal": float(mu_s[j]) if "tied_to" not in e else
            float(geom.frac[model.marker_names.index(e["marker"])] * mu_s[geom.tie[
                model.marker_names.index(e["marker"])]] + mu_s[j]),
            "fitted": value_full, "sd": float(sd_post[j]) if enabled[j] else 0.0,
            "data_share": share, "identifiable": share >= 0.5, "fixed": not bool(enabled[j]),
            "bound": bound_flag(value, lo_s[j], hi_s[j], sd_post[j], scale_near),
            "reason": "" if share >= 0.5 else "weakly determined: near its prior", **e}
        if not enabled[j]:
            d["reason"] = f"not fitted (CalibrationConfig.{flags[kind]} = False): the prior mean"
        out.append(d)
    return out


def chain_labels(model: HandModel, geom: ParametricView) -> dict[str, list]:
    """Chain label per DoF and per marker (the convention's fingers, else the chain's link)."""
    label: dict[str | None, str] = {None: "palm"}
    for d, ch in zip(model.dof_names, geom.dof_chain, strict=True):
        label.setdefault(ch, model.convention.finger_of(d) or str(ch))
    links = [geom.links[i] for i in geom.m_link]
    return {"dof": [label[c] for c in geom.dof_chain],
            "marker": [label.get(geom.link_chain[k], "palm") for k in links]}


def flexion_dofs(model: HandModel, geom: ParametricView) -> list[int]:
    """Flexion DoFs: the convention's, else joints parallel to their chain's last joint."""
    if model.convention.flexion:
        return [i for i, d in enumerate(model.dof_names) if d in model.convention.flexion]
    T = model.link_transforms(model.neutral())
    w = np.array([T[geom.links[c]][:3, :3] @ a for c, a in zip(geom.dof_child, geom.dof_axis,
                                                                 strict=True)]).reshape(-1, 3)
    out = []
    for ch in set(geom.dof_chain):
        idx = [i for i, c in enumerate(geom.dof_chain) if c == ch]
        last = w[idx[-1]]
        out += [i for i in idx if abs(w[i] @ last) > np.cos(np.deg2rad(20))]
    return sorted(out)


def check_flexed(model, geom, chains, q, config) -> list[str]:
    """Warning (list of one message, or empty) when the reference pose is flexed."""
    lim = np.deg2rad(config.max_flexion_deg)
    bad = [i for i in flexion_dofs(model, geom) if abs(q[i]) > lim]
    if not bad:
        return []
    by: dict[str, list[str]] = {}
    for i in bad:
        by.setdefault(chains["dof"][i], []).append(f"{model.dof_names[i]} "
                                                   f"{np.rad2deg(q[i]):.1f} deg")
    what = "; ".join(f"{f}: {', '.join(v)}" for f, v in by.items())
    msg = (f"reference pose is flexed ({what} beyond max_flexion_deg = "
           f"{config.max_flexion_deg:g} deg); these angles are the zero of every output angle "
           f"(--reference {config.reference})")
    log.warning("%s", msg)
    return [msg]
