"""A synthetic trial with artefacts for the ``view`` tests (shared by two test modules)."""

import numpy as np

from mocap2joints.calibration.subject import Subject
from mocap2joints.io import write_markers
from mocap2joints.kinematics.model import HandModel
from mocap2joints.synth import synthesize

# Artefacts added to the synthetic grasp (48 Hz, 270 frames; it already has short gaps
# and a spike): the index finger's markers lost for 0.5 s (its DoFs undetermined), and
# the palm markers for 0.25 s (palm not registered -> not converged).
INDEX_GONE = slice(120, 144)
PALM_GONE = slice(200, 212)


def make_artefact_trial(d):
    """Write ``d/trial.trc``, ``d/model.urdf``, ``d/markers.yaml``; return what a test needs."""
    ds = synthesize(5, "sample", n_grasps=1, n_validation=0)
    trial = ds.by_role("grasp")[0]
    s = ds.subjects[trial.subject]
    names = trial.markers.names
    pos = trial.markers.positions.copy()
    for n in ("I1", "I2", "I3"):
        pos[INDEX_GONE, names.index(n)] = np.nan
    for n in ("P1", "P2", "P3"):
        pos[PALM_GONE, names.index(n)] = np.nan
    path = d / "trial.trc"
    write_markers(path, trial.markers.replace(positions=pos))
    (d / "model.urdf").write_text(s.urdf)
    (d / "markers.yaml").write_text(s.markerset.to_yaml())
    subject = Subject(HandModel(s.urdf, s.markerset, source="true S1"), s.q_ref, name="S1")
    return {"path": path, "dir": d, "trial": trial, "subject": subject, "positions": pos}


# A label swap of two neighbouring index markers for 0.3 s and a 4-frame 25 mm ghost on
# R3 (as tests/test_robust.py builds them), on 3 s of a 120 Hz grasp: robust IK's flags.
SWAP_PAIR = ("I2", "I3")
SWAP_FRAMES = slice(120, 156)  # 0.3 s at 120 Hz
GHOST_MARKER = "R3"
GHOST_FRAMES = slice(230, 234)


def make_robust_trial(d):
    """Write ``d/robust.trc`` (and the model files); return what a test needs."""
    ds = synthesize(21, "full", rate_hz=120.0, n_grasps=1, n_validation=0)
    trial = ds.by_role("grasp")[0]
    s = ds.subjects[trial.subject]
    n = trial.markers.n_frames
    markers = trial.markers.slice_frames(n - 361, n)  # the last 3 s: closing and hold
    names = markers.names
    pos = markers.positions.copy()
    i, j = names.index(SWAP_PAIR[0]), names.index(SWAP_PAIR[1])
    pos[SWAP_FRAMES, [i, j]] = pos[SWAP_FRAMES, [j, i]]
    g = np.array([0.3, -0.8, 0.5])
    pos[GHOST_FRAMES, names.index(GHOST_MARKER)] += g / np.linalg.norm(g) * 25e-3
    path = d / "robust.trc"
    write_markers(path, markers.replace(positions=pos))
    (d / "model.urdf").write_text(s.urdf)
    (d / "markers.yaml").write_text(s.markerset.to_yaml())
    subject = Subject(HandModel(s.urdf, s.markerset, source="true S"), s.q_ref, name="S")
    return {"path": path, "dir": d, "subject": subject, "clean": markers.positions}
