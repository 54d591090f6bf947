"""Robust IK on the ``realistic`` synthetic profile: repair on vs off, against truth.

For each seed, every grasp / validation trial of ``synth --profile realistic`` is
converted with the true subject, with the robust step (swap repair + outlier
rejection, the default) and without it (``--no-repair``), and compared with the same
trial converted without its artefacts (identical noise, gaps and outliers: the
artefacts come from their own generator) and with the true angles.  Printed per
setting:

* swapped frames within 1 deg of the artefact-free angles;
* converged frames more than 10 deg off the truth (all of them, those the
  artefact-free conversion gets right, and the trials holding them);
* isolation: over the frames of each ghost and swap, the largest change of the palm
  rotation and of the DoFs of the fingers the artefact (and any artefact overlapping
  it, occlusion bursts and ``0,0,0`` samples included) is not on, against the
  artefact-free conversion (frames within 1 deg, and the largest change);
* frames converged and the conversion speed.

Then false positives: samples rejected and frames "repaired" by the robust step on
the artefact-free trials, and on a clean fast motion (``bench_convert.py``'s: every
DoF sweeping 70 % of its range at up to 0.6 Hz, 0.5 mm noise, ``--fast-frames`` at
480 Hz), with the robust step's share of the conversion time there.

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
from mocap2joints.kinematics.model import HandModel, load_model
from mocap2joints.pipeline import process_markers
from mocap2joints.synth import synthesize
from mocap2joints.synth.dataset import PROFILES

SETTINGS = {"repair (default)": Settings(),
            "no repair": replace(Settings(), robust=RobustConfig(repair_swaps=False,
                                                                 reject_outliers=False))}


def _diff(a, b):
    d = np.degrees(np.abs(a - b))
    return np.where(np.isnan(a) & np.isnan(b), 0.0, np.nan_to_num(d, nan=np.inf))


def _palm_deg(ra, rb):
    """Rotation angle [deg] between two (T, 4, 4) palm poses, per frame."""
    c = (np.einsum("tij,tij->t", ra[:, :3, :3], rb[:, :3, :3]) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _isolation(t, res, clean, r) -> None:
    """Other fingers' DoFs and the palm during each artefact, against artefact-free."""
    d = _diff(res.table.angles, clean.table.angles)
    palm = _palm_deg(res.ik.root_pose, clean.ik.root_pose)
    dofs = res.table.dof_names
    events = [(s["markers"], s["start_frame"], s["length_frames"]) for s in t.artefacts["swaps"]]
    events += [([g["marker"]], g["start_frame"], g["length_frames"])
               for g in t.artefacts["ghosts"]]
    # occlusion bursts and 0,0,0 samples are artefacts too (gaps the artefact-free trial
    # does not have, filled or undetermined): their fingers are not "other fingers"
    near = list(events) + [([z["marker"]], z["start_frame"], z["length_frames"])
                           for z in t.artefacts["zeros"]]
    near += [([b["marker"]], int(f), int(n)) for b in t.artefacts["bursts"] for f, n in b["gaps"]]
    for _markers, s, n in events:
        # the fingers of every artefact overlapping this one (+-10 frames: the filter)
        own = {m[0] for mk, s2, n2 in near if s2 < s + n + 10 and s < s2 + n2 + 10 for m in mk}
        others = [k for k, name in enumerate(dofs) if name[0] not in own]
        worst = np.maximum(d[s:s + n][:, others].max(axis=1), palm[s:s + n])
        r["iso"] += int(worst.size)
        r["iso_ok"] += int((worst <= 1.0).sum())
        r["iso_max"] = max(r["iso_max"], float(worst.max(initial=0.0)))


def _fast_clean(frames: int):
    """bench_convert.py's clean 480 Hz motion (a few short occlusions), uncalibrated."""
    from bench_convert import motion

    return motion(frames, seed=3), Subject.from_model(load_model())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--grasps", type=int, default=2)
    ap.add_argument("--validation", type=int, default=1)
    ap.add_argument("--fast-frames", type=int, default=24000)
    args = ap.parse_args()
    tot = {k: {"sw": 0, "sw_ok": 0, "bad": 0, "new_bad": 0, "bad_trials": set(), "conv": 0,
               "frames": 0, "s": 0.0, "iso": 0, "iso_ok": 0, "iso_max": 0.0}
           for k in SETTINGS}
    fp = {"rejected": 0, "swapped": 0, "frames": 0}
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
            fp["rejected"] += int(clean.table.quality["rejected"].sum())
            fp["swapped"] += int(clean.table.quality["swapped"].sum())
            fp["frames"] += int(clean.table.quality["swapped"].size)
            e_clean = np.nan_to_num(np.degrees(np.abs(clean.table.angles - t.q_rel)), nan=0.0)
            sw = np.zeros(t.markers.n_frames, bool)
            for a in t.artefacts["swaps"]:
                sw[a["start_frame"]:a["start_frame"] + a["length_frames"]] = True
            for name, st in SETTINGS.items():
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
                if bad.any():
                    r["bad_trials"].add(f"{seed}:{t.trial}")
                r["conv"] += int(conv.sum())
                r["frames"] += int(conv.size)
                r["s"] += dt
                _isolation(t, res, clean, r)
    print(f"machine: {cpu_model()} ({platform.machine()}), Python {platform.python_version()}")
    print(f"realistic profile, {args.seeds} seeds, {args.rate:g} Hz, {args.grasps} grasp + "
          f"{args.validation} validation trials per seed")
    for name, r in tot.items():
        print(f"{name:>17}: swapped frames within 1 deg {r['sw_ok']}/{r['sw']} "
              f"({100 * r['sw_ok'] / max(r['sw'], 1):.1f} %); converged frames > 10 deg off "
              f"truth {r['bad']} (new vs artefact-free: {r['new_bad']}; trials "
              f"{sorted(r['bad_trials'])}); converged {100 * r['conv'] / max(r['frames'], 1):.1f} %; "
              f"{r['frames'] / r['s']:.0f} frames/s")
        print(f"{'':>17}  isolation: artefact frames with the palm and other fingers within "
              f"1 deg {r['iso_ok']}/{r['iso']} ({100 * r['iso_ok'] / max(r['iso'], 1):.1f} %), "
              f"largest {r['iso_max']:.2f} deg")
    on, off = tot["repair (default)"], tot["no repair"]
    print(f"ratio repair/no-repair: time {on['s'] / off['s']:.2f}x")
    print(f"false positives on the artefact-free trials: {fp['rejected']} samples rejected, "
          f"{fp['swapped']} frames swapped in {fp['frames']} frames")
    if args.fast_frames:
        traj, sub = _fast_clean(args.fast_frames)
        times = {}
        for name, st in SETTINGS.items():
            best = np.inf
            for _ in range(3):
                t0 = time.process_time()
                res = process_markers(traj, sub, settings=st)
                best = min(best, time.process_time() - t0)
            times[name] = best
            if name == "repair (default)":
                q = res.table.quality
                print(f"clean fast motion ({args.fast_frames} frames, 480 Hz): "
                      f"{int(q['rejected'].sum())} samples rejected, {int(q['swapped'].sum())} "
                      f"frames swapped, {int((~q['converged']).sum())} frames not converged")
        print(f"  convert CPU (best of 3): repair {times['repair (default)']:.2f} s, no repair "
              f"{times['no repair']:.2f} s, ratio "
              f"{times['repair (default)'] / times['no repair']:.2f}x")


if __name__ == "__main__":
    main()
