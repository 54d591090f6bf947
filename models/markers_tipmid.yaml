# Alternative, sparser marker set: 3 palm markers, then 2 per digit (a marker on the
# middle of the middle phalanx -- the metacarpal for the thumb -- and one on the nail).
# 13 markers; labels in files are prefixed with R (right hand), e.g. RIMID.
# Limits of this layout (what the markers can determine):
# - the thumb's TM and TI are followed by one marker (the nail): two TM/TI solutions fit
#   it exactly (a mirror "twin"); IK follows the branch of the first frame, and near a
#   straight thumb IP the two joints are barely separable (large errors under noise);
# - one extended pose cannot locate the MCP centres (no marker over the MCP): calibration
#   keeps the model's finger bases and says so.
# Prefer models/markers19.yaml when the thumb matters.
palm: [P1, P2, P3]
markers:
  P1: {link: palm, offset: [0.060, 0.024, 0.016], label: RP1}
  P2: {link: palm, offset: [0.050, -0.028, 0.016], label: RP2}
  P3: {link: palm, offset: [0.012, -0.004, 0.018], label: RP3}
  TMID: {link: thumb_metacarpal, offset: [0.04694, 0.008, 0.0], label: RTMID}
  TTIP: {link: thumb_distal, offset: [0.01773, 0.006, 0.0], label: RTTIP}
  IMID: {link: index_middle, offset: [0.01337, 0.0, 0.007], label: RIMID}
  ITIP: {link: index_distal, offset: [0.01088, 0.0, 0.006], label: RITIP}
  MMID: {link: middle_middle, offset: [0.01590, 0.0, 0.007], label: RMMID}
  MTIP: {link: middle_distal, offset: [0.01212, 0.0, 0.006], label: RMTIP}
  RMID: {link: ring_middle, offset: [0.01543, 0.0, 0.007], label: RRMID}
  RTIP: {link: ring_distal, offset: [0.01201, 0.0, 0.006], label: RRTIP}
  LMID: {link: little_middle, offset: [0.01094, 0.0, 0.007], label: RLMID}
  LTIP: {link: little_distal, offset: [0.01043, 0.0, 0.006], label: RLTIP}
