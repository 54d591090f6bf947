"""``mocap2joints view`` on a 10-minute trial: page size, build time, browser load.

* size: a 10-minute 480 Hz trial (288,000 frames, 19 markers, 0.5 mm noise, the palm
  moving through the lab; the motion of ``bench_convert.py``) viewed at the default
  30 fps (18,001 frames shown) by the real command in a fresh process.  Target: the
  page < ~20 MB.  Baseline, side by side: the same traces as plotly animation frames
  (one figure copy per frame, ``go.Frame``), measured on the first 300 shown frames
  and scaled to all of them.
* build: wall time of the command (read, pipeline, kinematics, writing).
* browser (when Chromium and playwright are there): time until the page is drawn, and
  the mean time of one slider step, in headless Chromium (software WebGL).

Run: ``python benchmarks/bench_view.py [--minutes 10]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_convert import RATE, machine, motion


def plotly_frames_bytes(view, n: int) -> float:
    """Bytes per shown frame of the per-frame-copy baseline (plotly ``go.Frame``)."""
    import plotly.graph_objects as go

    def traces(k):
        mm = 1e3 * view.model_markers[k]
        pts = 1e3 * view.model_points[k]
        seg = np.full((3 * len(view.bones), 3), np.nan)
        for i, (a, b) in enumerate(view.bones):
            seg[3 * i], seg[3 * i + 1] = pts[a], pts[b]
        T = view.T_lab_palm[k]
        meas = 1e3 * (view.measured[k] - T[:3, 3]) @ T[:3, :3]
        return [go.Scatter3d(x=seg[:, 0], y=seg[:, 1], z=seg[:, 2], mode="lines"),
                go.Scatter3d(x=mm[:, 0], y=mm[:, 1], z=mm[:, 2], mode="markers"),
                go.Scatter3d(x=meas[:, 0], y=meas[:, 1], z=meas[:, 2], mode="markers",
                             marker={"color": view.residual_mm[k]})]

    def size(m):
        fig = go.Figure(data=traces(0), frames=[go.Frame(data=traces(k), name=str(k))
                                                for k in range(m)])
        return len(fig.to_html(include_plotlyjs=False, full_html=False).encode())

    return (size(n) - size(n // 2)) / (n - n // 2)


def browser_timing(html: Path, steps: int = 20) -> tuple[float, float] | None:
    exe = os.environ.get("M2J_CHROMIUM") or shutil.which("chromium")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return None
    if not exe:
        return None
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=exe, args=[
            "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        page = b.new_page(viewport={"width": 1400, "height": 1000})
        t0 = time.perf_counter()
        page.goto(html.as_uri())
        page.wait_for_function("document.body.dataset.frame === '0'", timeout=600_000)
        load = time.perf_counter() - t0
        slider = page.get_by_role("slider", name="frame")
        t0 = time.perf_counter()
        for k in range(1, steps + 1):
            slider.fill(str(k * 500))
            page.wait_for_function(f"document.body.dataset.frame === '{k * 500}'")
        step = (time.perf_counter() - t0) / steps
        b.close()
    return load, step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    args = ap.parse_args()
    from plotly.offline import get_plotlyjs

    from mocap2joints.calibration.subject import Subject
    from mocap2joints.evaluation.view import build_view
    from mocap2joints.io import write_markers
    from mocap2joints.kinematics.model import load_model

    print(f"machine: {machine()}")
    n = int(args.minutes * 60 * RATE)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        trial = tmp / "long.trc"
        write_markers(trial, motion(n))
        # warm-up (numba compile / cache load) on a short trial, not timed
        short = tmp / "short.trc"
        write_markers(short, motion(2000))
        subprocess.run([sys.executable, "-m", "mocap2joints", "view", str(short), "-o",
                        str(tmp / "short.html")], check=True, capture_output=True)
        out = tmp / "long.html"
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "mocap2joints", "view", str(trial), "-o",
                               str(out)], capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise SystemExit(proc.stderr)
        size = out.stat().st_size
        js = len(get_plotlyjs().encode())
        view = build_view(short, Subject.from_model(load_model()))
        shown = int(round(args.minutes * 60 * 30)) + 1
        ours_per_frame = (size - js) / shown
        base_per_frame = plotly_frames_bytes(view, min(300, view.n_frames - 1))
        print(f"trial: {args.minutes:g} min at {RATE:g} Hz = {n} frames; shown at 30 fps: {shown}")
        print(f"page: {size / 1e6:.1f} MB (plotly.js {js / 1e6:.1f} MB + data "
              f"{(size - js) / 1e6:.1f} MB = {ours_per_frame:.0f} bytes per shown frame); "
              f"command wall time {wall:.1f} s")
        print(f"baseline, plotly animation frames (per-frame figure copies): "
              f"{base_per_frame:.0f} bytes per shown frame -> "
              f"{(js + base_per_frame * shown) / 1e6:.0f} MB for this trial; "
              f"ratio {base_per_frame / ours_per_frame:.1f}x per frame")
        timing = browser_timing(out)
        if timing is None:
            print("browser: skipped (no Chromium or playwright)")
        else:
            print(f"browser (headless Chromium, software WebGL): drawn {timing[0]:.1f} s after "
                  f"opening; one slider step {1e3 * timing[1]:.0f} ms")


if __name__ == "__main__":
    main()
