"""Synthetic dataset generator (stand-in for the paper's recordings; SYNTHETIC data).

No real dataset can be downloaded, so the demo and the tests run on data made here.
:func:`synthesize` builds everything in memory (:class:`SynthDataset`: per trial the
measured :class:`~mocap2joints.trajectories.MarkerTrajectories` plus every truth,
including noise-free arrays); :func:`write_dataset` writes it to a folder::

    manifest.csv       subject,trial,file,role,object,glove,markerset,model
                       (paths relative to the folder; role reference|grasp|validation;
                       empty glove/markerset/model = none / defaults)
    trials/<trial>.c3d|.trc   measured markers in the capture frame S_MC
    glove/<trial>.csv  simulated glove of the validation subject: time [s], G1..G5 [V]
                       (also for S2_ref, the glove's reading at the reference pose)
    truth/<trial>.csv  true joint angles per frame [deg], relative to the subject's
                       reference pose (q - q_ref, the pipeline's output convention)
    truth/subjects/<subject>/model.urdf    true hand (scaled segments and bases)
    truth/subjects/<subject>/markers.yaml  true marker set
    truth/subjects/<subject>/truth.json    segment lengths [m], reference angles [rad,
                       deg], size factor, marker offsets [m], glove model (S2)
    truth/trials.json  per trial: hold start/end [s], injected gaps and outliers,
                       static window frames, true static posture [deg rel. reference],
                       glove true linearised H
    truth/dataset.json seed, profile, latent posture model, package version
    README.md          what this is (SYNTHETIC), seed, the exact command, version

Subjects: ``S1`` (prior subject: ``S1_ref`` + grasps ``S1_g001 ...``) and ``S2``
(validation subject wearing the glove: ``S2_ref`` + ``S2_v001 ...``).  See
:mod:`~mocap2joints.synth.hands` (subjects), :mod:`~mocap2joints.synth.postures`
(latent-synergy grasps), :mod:`~mocap2joints.synth.trials` (palm motion, noise, gaps,
outliers) and :mod:`~mocap2joints.synth.glove_sim` (glove).
"""

from __future__ import annotations

from mocap2joints.synth.dataset import (
           PROFILES,
           SynthDataset,
           SynthProfile,
           SynthSubject,
           SynthTrial,
           synthesize,
)
from mocap2joints.synth.glove_sim import GLOVE_SENSORS, GloveModel, play_operator
from mocap2joints.synth.hands import forward_markers
from mocap2joints.synth.postures import OBJECTS, LatentPostureModel, default_latent_model
from mocap2joints.synth.trials import Gap, Outlier, static_window_frames
from mocap2joints.synth.writer import write_dataset

__all__ = ["synthesize", "write_dataset", "SynthDataset", "SynthSubject", "SynthTrial",
           "SynthProfile", "PROFILES", "GloveModel", "GLOVE_SENSORS", "play_operator",
           "LatentPostureModel", "default_latent_model", "OBJECTS", "Gap", "Outlier",
           "forward_markers", "static_window_frames"]
