# Default 19-marker set (after Fu & Santello 2010, as used by Bianchi et al.): 3 on the
# dorsal palm, 4 on the thumb (metacarpal shaft, over MCP, over IP, nail), 3 on each
# finger (over PIP, over DIP, nail).  Offsets [m] in the link frame of models/hand15.urdf;
# dorsal skin-marker height 6-8 mm.  Schema: see README "Marker sets".
palm: [P1, P2, P3]
markers:
  P1: {link: palm, offset: [0.060, 0.024, 0.016]}
  P2: {link: palm, offset: [0.050, -0.028, 0.016]}
  P3: {link: palm, offset: [0.012, -0.004, 0.018]}
  T1: {link: thumb_metacarpal, offset: [0.02347, 0.008, 0.0]}
  T2: {link: thumb_metacarpal, offset: [0.04694, 0.008, 0.0]}
  T3: {link: thumb_proximal, offset: [0.03665, 0.007, 0.0]}
  T4: {link: thumb_distal, offset: [0.01773, 0.006, 0.0]}
  I1: {link: index_proximal, offset: [0.04582, 0.0, 0.008]}
  I2: {link: index_middle, offset: [0.02674, 0.0, 0.007]}
  I3: {link: index_distal, offset: [0.01088, 0.0, 0.006]}
  M1: {link: middle_proximal, offset: [0.04974, 0.0, 0.008]}
  M2: {link: middle_middle, offset: [0.03179, 0.0, 0.007]}
  M3: {link: middle_distal, offset: [0.01212, 0.0, 0.006]}
  R1: {link: ring_proximal, offset: [0.04563, 0.0, 0.008]}
  R2: {link: ring_middle, offset: [0.03086, 0.0, 0.007]}
  R3: {link: ring_distal, offset: [0.01201, 0.0, 0.006]}
  L1: {link: little_proximal, offset: [0.03815, 0.0, 0.008]}
  L2: {link: little_middle, offset: [0.02188, 0.0, 0.007]}
  L3: {link: little_distal, offset: [0.01043, 0.0, 0.006]}
