"""Robust IK on the ``realistic`` synthetic profile: repair on vs off, against truth.

For each seed, every grasp / validation trial of ``synth --profile realistic`` is
converted with the true subject, with the robust step (swap repair + outlier
rejection, the default) and without it (``--no-repair``), and compared with the same
trial converted without its artefacts (identical noise, gaps and outliers: the
artefacts come from their own generator) and with the true angles.  Printed per
setting: swapped frames within 1 deg of the artefact-free angles, converged frames
more than 10 deg off the truth (all of them, and those the artefact-free conversion
gets right), frames converged, and the conversion time.

    PYTHONPATH=src python benchmarks/bench_robust.py [--seeds 8 --rate 240 --grasps 2]
"""

from __future__ import annotations

import argparse
import platform
import time
from dataclasses import replace

import numpy as np
from _machine import cpu_model

from mocap2joints.calibration.subject import Subject
from mocap2joints.config import RobustConfig, Settings
from mocap2joints.io.lost import mark_lost_samples
from mocap2joints.kinematics.model import HandModel
from mocap2joints.pipeline import process_markers
from mocap2joints.synth import synthesize
from mocap2joints.synth.dataset import PROFILES


def _diff(a, b):
    d = np.degrees(np.abs(a - b))
    return np.where(np.isnan(a) & np.isnan(b), 0.0, np.nan_to_num(d, nan=np.inf))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--grasps", type=int, default=2)
    ap.add_argument("--validation", type=int, default=1)
    args = ap.parse_args()
    settings = {"repair (default)": Settings(),
                "no repair": replace(Settings(), robust=RobustConfig(repair_swaps=False,
                                                                     reject_outliers=False))}
    tot = {k: {"sw": 0, "sw_ok": 0, "bad": 0, "new_bad": 0, "conv": 0, "frames": 0, "s": 0.0}
           for k in settings}
    prof = PROFILES["realistic"]
    for seed in range(args.seeds):
        kw = dict(rate_hz=args.rate, n_grasps=args.grasps, n_validation=args.validation)
        ds = synthesize(seed, prof, **kw)
        ref = synthesize(seed, replace(prof, name="plain"), **kw)
        for t, tc in zip(ds.trials, ref.trials, strict=True):
            if t.role == "reference":
                continue
            s = ds.subjects[t.subject]
            sub = Subject(HandModel(s.urdf, s.markerset), s.q_ref, name=t.subject)
            raw = mark_lost_samples(t.markers.replace(positions=t.markers.positions.copy(),
                                                      meta=dict(t.markers.meta)))
            clean = process_markers(tc.markers, sub)
            e_clean = np.nan_to_num(np.degrees(np.abs(clean.table.angles - t.q_rel)), nan=0.0)
            sw = np.zeros(t.markers.n_frames, bool)
            for a in t.artefacts["swaps"]:
                sw[a["start_frame"]:a["start_frame"] + a["length_frames"]] = True
            for name, st in settings.items():
                t0 = time.perf_counter()
                res = process_markers(raw, sub, settings=st)
                dt = time.perf_counter() - t0
                conv = res.table.quality["converged"]
                e = np.nan_to_num(np.degrees(np.abs(res.table.angles - t.q_rel)), nan=0.0)
                bad = conv & (e.max(axis=1) > 10.0)
                d = _diff(res.table.angles, clean.table.angles)
                r = tot[name]
                r["sw"] += int(sw.sum())
                r["sw_ok"] += int((d[sw].max(axis=1) <= 1.0).sum())
                r["bad"] += int(bad.sum())
                r["new_bad"] += int((bad & (e_clean.max(axis=1) <= 10.0)).sum())
                r["conv"] += int(conv.sum())
                r["frames"] += int(conv.size)
                r["s"] += dt
    print(f"machine: {cpu_model()} ({platform.machine()}), Python {platform.python_version()}")
    print(f"realistic profile, {args.seeds} seeds, {args.rate:g} Hz, {args.grasps} grasp + "
          f"{args.validation} validation trials per seed")
    for name, r in tot.items():
        print(f"{name:>17}: swapped frames within 1 deg {r['sw_ok']}/{r['sw']} "
              f"({100 * r['sw_ok'] / max(r['sw'], 1):.1f} %); converged frames > 10 deg off "
              f"truth {r['bad']} (new vs artefact-free: {r['new_bad']}); converged "
              f"{100 * r['conv'] / max(r['frames'], 1):.1f} %; {r['frames'] / r['s']:.0f} frames/s")
    on, off = tot["repair (default)"], tot["no repair"]
    print(f"ratio repair/no-repair: swapped frames within 1 deg "
          f"{(on['sw_ok'] / max(on['sw'], 1)) / max(off['sw_ok'] / max(off['sw'], 1), 1e-9):.2f}x; "
          f"time {on['s'] / off['s']:.2f}x")


if __name__ == "__main__":
    main()
