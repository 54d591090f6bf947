# Default 19-marker set (Fu & Santello 2010, as used by Bianchi et al.): 3 on the dorsal
# palm, 4 on the thumb (metacarpal shaft, over MCP, over IP, nail) and 3 on each finger
# over the MCP, PIP and DIP joints.  Markers over the joints make one extended reference
# pose enough to locate every joint centre (phalanx length = distance between joint
# markers, as in the paper).  Offsets [m] in the link frame of models/hand15.urdf; dorsal
# skin-marker height 6-8 mm.  Schema: see README "Marker sets".
palm: [P1, P2, P3]
markers:
  P1: {link: palm, offset: [0.060, 0.024, 0.016]}
  P2: {link: palm, offset: [0.050, -0.028, 0.016]}
  P3: {link: palm, offset: [0.012, -0.004, 0.018]}
  T1: {link: thumb_metacarpal, offset: [0.02347, 0.008, 0.0]}
  T2: {link: thumb_metacarpal, offset: [0.04694, 0.008, 0.0]}
  T3: {link: thumb_proximal, offset: [0.03665, 0.007, 0.0]}
  T4: {link: thumb_distal, offset: [0.01773, 0.006, 0.0]}
  I1: {link: index_proximal, offset: [0.0, 0.0, 0.010]}
  I2: {link: index_proximal, offset: [0.04582, 0.0, 0.008]}
  I3: {link: index_middle, offset: [0.02674, 0.0, 0.007]}
  M1: {link: middle_proximal, offset: [0.0, 0.0, 0.010]}
  M2: {link: middle_proximal, offset: [0.04974, 0.0, 0.008]}
  M3: {link: middle_middle, offset: [0.03179, 0.0, 0.007]}
  R1: {link: ring_proximal, offset: [0.0, 0.0, 0.010]}
  R2: {link: ring_proximal, offset: [0.04563, 0.0, 0.008]}
  R3: {link: ring_middle, offset: [0.03086, 0.0, 0.007]}
  L1: {link: little_proximal, offset: [0.0, 0.0, 0.010]}
  L2: {link: little_proximal, offset: [0.03815, 0.0, 0.008]}
  L3: {link: little_middle, offset: [0.02188, 0.0, 0.007]}
