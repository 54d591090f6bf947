# SYNTHETIC true marker set of subject S2 (offsets [m] in the links of model.urdf)
palm: [P1, P2, P3]
markers:
  P1: {link: palm, offset: [0.057871175, 0.02314847, 0.016]}
  P2: {link: palm, offset: [0.048225979, -0.027006549, 0.016]}
  P3: {link: palm, offset: [0.011574235, -0.003858078, 0.018]}
  T1: {link: thumb_metacarpal, offset: [0.023153599, 0.008, 0.0]}
  T2: {link: thumb_metacarpal, offset: [0.046307198, 0.008, 0.0]}
  T3: {link: thumb_proximal, offset: [0.035854935, 0.007, 0.0]}
  T4: {link: thumb_distal, offset: [0.017539721, 0.006, 0.0]}
  I1: {link: index_proximal, offset: [0.0, 0.0, 0.01]}
  I2: {link: index_proximal, offset: [0.042157119, 0.0, 0.008]}
  I3: {link: index_middle, offset: [0.024134467, 0.0, 0.007]}
  M1: {link: middle_proximal, offset: [0.0, 0.0, 0.01]}
  M2: {link: middle_proximal, offset: [0.045079823, 0.0, 0.008]}
  M3: {link: middle_middle, offset: [0.033195368, 0.0, 0.007]}
  R1: {link: ring_proximal, offset: [0.0, 0.0, 0.01]}
  R2: {link: ring_proximal, offset: [0.043620513, 0.0, 0.008]}
  R3: {link: ring_middle, offset: [0.02924352, 0.0, 0.007]}
  L1: {link: little_proximal, offset: [0.0, 0.0, 0.01]}
  L2: {link: little_proximal, offset: [0.037593252, 0.0, 0.008]}
  L3: {link: little_middle, offset: [0.020730403, 0.0, 0.007]}
