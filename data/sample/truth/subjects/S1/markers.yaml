# SYNTHETIC true marker set of subject S1 (offsets [m] in the links of model.urdf)
palm: [P1, P2, P3]
markers:
  P1: {link: palm, offset: [0.057115071, 0.022846028, 0.016]}
  P2: {link: palm, offset: [0.047595893, -0.0266537, 0.016]}
  P3: {link: palm, offset: [0.011423014, -0.003807671, 0.018]}
  T1: {link: thumb_metacarpal, offset: [0.024148342, 0.008, 0.0]}
  T2: {link: thumb_metacarpal, offset: [0.048296685, 0.008, 0.0]}
  T3: {link: thumb_proximal, offset: [0.031612973, 0.007, 0.0]}
  T4: {link: thumb_distal, offset: [0.018310171, 0.006, 0.0]}
  I1: {link: index_proximal, offset: [0.0, 0.0, 0.01]}
  I2: {link: index_proximal, offset: [0.044209638, 0.0, 0.008]}
  I3: {link: index_middle, offset: [0.02381554, 0.0, 0.007]}
  M1: {link: middle_proximal, offset: [0.0, 0.0, 0.01]}
  M2: {link: middle_proximal, offset: [0.045697373, 0.0, 0.008]}
  M3: {link: middle_middle, offset: [0.028868033, 0.0, 0.007]}
  R1: {link: ring_proximal, offset: [0.0, 0.0, 0.01]}
  R2: {link: ring_proximal, offset: [0.042483463, 0.0, 0.008]}
  R3: {link: ring_middle, offset: [0.030928863, 0.0, 0.007]}
  L1: {link: little_proximal, offset: [0.0, 0.0, 0.01]}
  L2: {link: little_proximal, offset: [0.037074209, 0.0, 0.008]}
  L3: {link: little_middle, offset: [0.021477617, 0.0, 0.007]}
