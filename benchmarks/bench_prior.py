"""Sweep: prior-regularised IK and per-frame sd on synthetic trials, over seeds.

Run: ``python benchmarks/bench_prior.py [--seeds 3] [--trials 3]``.

For each seed a synthetic "sample" dataset (48 Hz) is generated; the prior is fitted
on the true static postures of grasps 2.. and trials 1..``--trials`` are processed
with their true subject:

* **occluded finger**: the index, ring or thumb markers are removed for 1 s during the
  hold (default filter); the filled DoFs' RMS error is printed beside the oracle's
  (the conditional Gaussian of the same prior given the *true* visible DoFs) and the
  prior mean's, with the share of errors inside 2 sd;
* **sd coverage**: 0.5 mm Gaussian noise on the clean markers, no gaps; share of all
  (frame, DoF) angles within 2 sd of the truth, for no filter / the default moving
  average, joint palm (default) / Kabsch palm.
"""

from __future__ import annotations

import argparse
import platform
import time
from dataclasses import replace

import numpy as np
from _machine import cpu_model

from mocap2joints.calibration.subject import Subject
from mocap2joints.config import FilterConfig, PalmConfig, PosteriorConfig, Settings
from mocap2joints.kinematics.model import HandModel
from mocap2joints.pipeline import process_markers
from mocap2joints.synergy.priors import fit_prior, save_prior
from mocap2joints.synth import synthesize

FINGERS = {"index": ("I", ("IA", "IM", "IP")), "ring": ("R", ("RA", "RM", "RP")),
           "thumb": ("T", ("TR", "TA", "TM", "TI"))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--out", default="/tmp/bench_prior.npz", help="where the prior is written")
    a = ap.parse_args()
    print(f"machine: {cpu_model()}, Python {platform.python_version()}, numpy {np.__version__}")
    t0 = time.perf_counter()
    occl: dict[str, list] = {k: [] for k in FINGERS}
    cover: dict[tuple[str, str], list] = {}
    for seed in range(a.seeds):
        ds = synthesize(100 + seed, "sample")
        grasps = ds.by_role("grasp")
        prior = fit_prior(np.array([g.q_rel[g.static_frames].mean(axis=0) for g in grasps[1:]]))
        save_prior(a.out, prior)
        rate = grasps[0].markers.rate_hz
        occ = slice(int(2 * rate), int(3 * rate))
        rng = np.random.default_rng(seed)
        for trial in grasps[:a.trials]:
            s = ds.subjects[trial.subject]
            subj = Subject(HandModel(s.urdf, s.markerset, source="true"), s.q_ref)
            for name, (prefix, dofs) in FINGERS.items():
                pos = trial.markers.positions.copy()
                for k, m in enumerate(trial.markers.names):
                    if m.startswith(prefix):
                        pos[occ, k] = np.nan
                res = process_markers(trial.markers.replace(positions=pos), subj,
                                      settings=replace(Settings(), posterior=PosteriorConfig(
                                          prior=a.out)))
                names = list(res.table.dof_names)
                u = [names.index(d) for d in dofs]
                d = [i for i in range(len(names)) if i not in u]
                truth = trial.q_rel[occ]
                mu, P = prior.mean, prior.covariance
                G = P[np.ix_(u, d)] @ np.linalg.inv(P[np.ix_(d, d)])
                oracle = mu[u] + (truth[:, d] - mu[d]) @ G.T
                err = res.table.angles[occ][:, u] - truth[:, u]
                sd = np.column_stack([res.table.quality[f"sd_{n}"] for n in dofs])[occ]
                occl[name].append((np.mean(err**2), np.mean((oracle - truth[:, u]) ** 2),
                                   np.mean((mu[u] - truth[:, u]) ** 2),
                                   np.mean(np.abs(err) <= 2 * sd)))
            pos = trial.clean + rng.normal(0.0, 0.5e-3, trial.clean.shape)
            for filt in ("none", "moving_average"):
                for palm in ("joint", "kabsch"):
                    st = replace(Settings(), filter=FilterConfig(kind=filt),
                                 palm=PalmConfig(method=palm),
                                 gaps=replace(Settings().gaps, max_gap_s=0.0),
                                 posterior=PosteriorConfig(uncertainty=True))
                    res = process_markers(trial.markers.replace(positions=pos), subj,
                                          settings=st)
                    sd = np.column_stack([res.table.quality[f"sd_{n}"]
                                          for n in res.table.dof_names])
                    z = np.abs(res.table.angles - trial.q_rel) / sd
                    cover.setdefault((filt, palm), []).append(z[np.isfinite(z)] <= 2)
    n = a.seeds * a.trials
    print(f"\noccluded finger for 1 s ({n} trials, {a.seeds} seeds, default filter): RMS error "
          "of the filled DoFs [deg]")
    print("finger   filled   oracle   prior mean   filled/oracle   within 2 sd")
    for name, rows in occl.items():
        r = np.array(rows)
        f, o, m = (float(np.rad2deg(np.sqrt(r[:, k].mean()))) for k in range(3))
        print(f"{name:7s} {f:7.2f}  {o:7.2f}  {m:10.2f}  {f / o:13.2f}   {100 * r[:, 3].mean():9.1f} %")
    print("\n2-sd coverage of the sd columns, 0.5 mm marker noise (target 95 %)")
    for (filt, palm), parts in cover.items():
        c = np.concatenate(parts)
        print(f"filter {filt:15s} palm {palm:7s}: {100 * c.mean():5.1f} % of {c.size} angles")
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
