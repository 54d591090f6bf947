"""The ``view`` page: the trial's arrays encoded once, and the HTML around them.

Arrays are stored as little-endian int16 (a documented scale per array, ``-32768`` =
missing) or float32, in base64, inside one JSON block that ``_view.js`` reads.
"""

from __future__ import annotations

import base64
import json
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from mocap2joints.evaluation.view_trial import STATE_CODES, TrialView, time_bands
from mocap2joints.io.files import json_default

__all__ = ["encode_f32", "encode_i16", "json_safe", "page_html", "page_payload"]

_MISSING_I16 = -32768
_I16_MAX = 32000


def encode_i16(a: np.ndarray, *, resolution: float) -> dict[str, Any]:
    """``a`` as base64 little-endian int16: ``value = int * scale``, -32768 = missing.

    ``scale`` is ``resolution`` unless the largest magnitude needs a coarser one.
    """
    a = np.asarray(a, dtype=float)
    finite = np.isfinite(a)
    peak = float(np.abs(a[finite]).max()) if finite.any() else 0.0
    scale = max(float(resolution), peak / _I16_MAX)
    q = np.full(a.shape, _MISSING_I16, dtype="<i2")
    q[finite] = np.round(a[finite] / scale).astype("<i2")
    return {"scale": scale, "shape": list(a.shape),
            "data": base64.b64encode(q.tobytes()).decode("ascii")}


def encode_f32(a: np.ndarray) -> dict[str, Any]:
    """``a`` as base64 little-endian float32."""
    a = np.ascontiguousarray(a, dtype="<f4")
    return {"shape": list(a.shape), "data": base64.b64encode(a.tobytes()).decode("ascii")}


def json_safe(obj: Any) -> Any:
    """``obj`` with NaN / inf floats as None (JSON has no NaN) and numpy scalars as Python's."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def page_payload(view: TrialView) -> dict[str, Any]:
    """The JSON the page reads: every array once (see the module docstring)."""
    finite = view.measured[np.isfinite(view.measured[:, :, 0])]
    centre = np.median(finite, axis=0) if finite.size else np.zeros(3)
    T = view.T_lab_palm.copy()
    T[:, :3, 3] -= centre  # lab positions on the page are relative to the trial's centre
    info = json_safe(view.info)
    bands, merged = time_bands(view.time, view.converged)
    info["band_merge_gap_s"] = merged
    view_pair = (view.swap_pair if view.swap_pair is not None
                 else np.full((view.n_frames, 2), -1, np.int64))
    sw_k = np.flatnonzero((view_pair >= 0).all(axis=1))
    return {
        "trial": Path(view.trial).name, "trial_path": view.trial, "subject": view.subject,
        "dofs": list(view.dof_names), "markers": list(view.marker_names),
        "n_frames": view.n_frames, "frames": encode_f32(view.frames.astype(float)),
        "time": encode_f32(view.time),
        "lab_centre_mm": [float(v) for v in 1e3 * centre],
        "measured": encode_i16(1e3 * (view.measured - centre), resolution=0.05),
        "state": {"shape": list(view.state.shape),
                  "data": base64.b64encode(view.state.astype("i1").tobytes()).decode("ascii")},
        "state_codes": STATE_CODES,
        "T_lab_palm": encode_f32(np.concatenate([T[:, :3, :3].reshape(-1, 9), 1e3 * T[:, :3, 3]],
                                          axis=1)),
        "model_markers": encode_i16(1e3 * view.model_markers, resolution=0.05),
        "model_points": encode_i16(1e3 * view.model_points, resolution=0.05),
        "bones": [list(b) for b in view.bones],
        "residual": encode_i16(view.residual_mm, resolution=0.01),
        "angles": encode_i16(np.rad2deg(view.angles), resolution=0.01),
        "converged": [int(v) for v in view.converged],
        "rejected": {"k": view.rejected_index[:, 0].tolist(), "m": view.rejected_index[:, 1].tolist(),
                     "xyz": [[float(v) for v in r] for r in 1e3 * (view.rejected_pos - centre)]},
        "swaps": {"k": sw_k.tolist(), "a": view_pair[sw_k, 0].tolist(),
                  "b": view_pair[sw_k, 1].tolist()},
        "bands": bands,
        "events": json_safe(view.events),
        "units": {"positions": "mm", "angles": "deg", "residual": "mm", "time": "s"},
        "info": info,
    }


def page_html(view: TrialView, plotly_js: str) -> str:
    """The self-contained page of ``view``, with ``plotly_js`` (plotly.js source) inline."""
    payload = json.dumps(page_payload(view), default=json_default, separators=(",", ":"),
                         allow_nan=False)
    js = resources.files("mocap2joints.evaluation").joinpath("_view.js").read_text("utf-8")
    css = resources.files("mocap2joints.evaluation").joinpath("_view.css").read_text("utf-8")
    payload = payload.replace("</", "<\\/")  # '</' would end the script element early
    title = _escape(f"{Path(view.trial).name} - mocap2joints view")
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"<title>{title}</title>\n<style>\n{css}</style>\n"
        f"<script>\n{plotly_js}\n</script>\n</head>\n<body>\n{_BODY}\n"
        f"<script type=\"application/json\" id=\"m2j-data\">{payload}"
        f"</script>\n<script>\n{js}\n</script>\n</body>\n</html>\n")


def _escape(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


_BODY = """<header id="m2j-header"><h1 id="m2j-title"></h1><div id="m2j-facts"></div></header>
<div id="m2j-controls">
  <button id="m2j-play" type="button">Play</button>
  <button id="m2j-pause" type="button">Pause</button>
  <input id="m2j-slider" type="range" min="0" max="0" step="1" value="0" aria-label="frame">
  <span id="m2j-frame-label"></span>
  <span class="m2j-frame-toggle">
    <label><input type="radio" name="m2j-frame" value="palm" checked> palm frame S_H</label>
    <label><input type="radio" name="m2j-frame" value="lab"> lab frame S_MC</label>
  </span>
</div>
<main id="m2j-main"><div id="m2j-3d"></div><div id="m2j-angles"></div></main>
<footer id="m2j-legend"></footer>"""
