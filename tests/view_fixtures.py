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
