# mocap2joints default right hand: 15 DoF (TR TA TM TI IA IM IP MM MP RA RM RP LA LM LP).
# This file is the single source of models/hand15.urdf: `mocap2joints model` regenerates it.
#
# Frames: palm (root) frame S_H, origin at the wrist joint centre, +x distal, +y radial
# (towards the thumb), +z dorsal.  Every joint frame has its bone along local +x.
#
# Segment lengths: ratios of hand length from Buchholz, Armstrong & Goldstein (1992),
# "Anthropometric data for describing the kinematics of the human hand", Ergonomics
# 35(3):261-273, Table 1 (thumb MC .251 PP .196 DP .158; index MC .374 PP .245 MP .143
# DP .097; middle MC .373 PP .266 MP .170 DP .108; ring MC .336 PP .244 MP .165 DP .107;
# little MC .295 PP .204 MP .117 DP .093), times a hand length of 0.187 m (about the
# 50th percentile of adult hands); MCP centres sit at the metacarpal length from the
# wrist centre.  Joint limits: roughly the active ranges of motion
# reported by the AAOS (1965) and Hume et al. (1990), J Hand Surg 15(2):240-243,
# widened slightly for hyperextension.  Fingers have no DIP DoF: the distal phalanx
# is rigidly attached to the middle phalanx (SPEC section 2).
#
# Chain semantics: a chain starts at `base` (pose in the palm frame).  Each joint sits
# at the end of the previous joint's segment (along local +x, `segment: null` = zero
# length), rotated by the optional `rpy_deg`; `axis` is in the joint's own frame.
# `fixed` segments follow the last joint rigidly.  Links are named <chain>_<segment>
# (<chain>_<joint> for zero-length links).
name: mocap2joints_right_hand_15dof
root: palm
chains:
  thumb:
    base: {xyz: [0.020, 0.022, -0.010], rpy_deg: [0, 0, 0]}
    joints:
      - {name: TR, axis: [-1, 0, 0], limits_deg: [-15, 75], segment: null}
      - {name: TA, axis: [0, 0, 1], limits_deg: [-25, 50], rpy_deg: [0, 20, 45], segment: metacarpal}
      - {name: TM, axis: [0, 0, -1], limits_deg: [-20, 80], segment: proximal}
      - {name: TI, axis: [0, 0, -1], limits_deg: [-20, 90], segment: distal}
    fixed: []
    lengths: {metacarpal: 0.04694, proximal: 0.03665, distal: 0.02955}
  index:
    base: {xyz: [0.06605, 0.02300, 0.0], rpy_deg: [0, 0, 5]}
    joints:
      - {name: IA, axis: [0, 0, 1], limits_deg: [-25, 25], segment: null}
      - {name: IM, axis: [0, 1, 0], limits_deg: [-30, 95], segment: proximal}
      - {name: IP, axis: [0, 1, 0], limits_deg: [-10, 110], segment: middle}
    fixed: [distal]
    lengths: {proximal: 0.04582, middle: 0.02674, distal: 0.01814}
  middle:
    base: {xyz: [0.06969, 0.00300, 0.0], rpy_deg: [0, 0, 0]}
    joints:
      - {name: MM, axis: [0, 1, 0], limits_deg: [-30, 95], segment: proximal}
      - {name: MP, axis: [0, 1, 0], limits_deg: [-10, 110], segment: middle}
    fixed: [distal]
    lengths: {proximal: 0.04974, middle: 0.03179, distal: 0.02020}
  ring:
    base: {xyz: [0.06102, -0.01500, 0.0], rpy_deg: [0, 0, -5]}
    joints:
      - {name: RA, axis: [0, 0, -1], limits_deg: [-25, 25], segment: null}
      - {name: RM, axis: [0, 1, 0], limits_deg: [-30, 95], segment: proximal}
      - {name: RP, axis: [0, 1, 0], limits_deg: [-10, 110], segment: middle}
    fixed: [distal]
    lengths: {proximal: 0.04563, middle: 0.03086, distal: 0.02001}
  little:
    base: {xyz: [0.04563, -0.03100, 0.0], rpy_deg: [0, 0, -12]}
    joints:
      - {name: LA, axis: [0, 0, -1], limits_deg: [-25, 35], segment: null}
      - {name: LM, axis: [0, 1, 0], limits_deg: [-30, 95], segment: proximal}
      - {name: LP, axis: [0, 1, 0], limits_deg: [-10, 110], segment: middle}
    fixed: [distal]
    lengths: {proximal: 0.03815, middle: 0.02188, distal: 0.01739}
