# The deviations of deviations.yaml on the unicycles of configs/experiment1_unicycle.yaml
# (Khepera III kinematics, laser and EKF localization, avoidance): robot 2 from 50 s to
# 80 s pushed by a 3 cm/s bias, slipping (its wheels turn as commanded, the ground moves
# 30 % of that; its odometry does not know), or localizing against a map shifted by
# (15, -10) cm; the paper's equal gains and the unequal ones, k_o = 2; 100 s, two seeds
# (the odometry and laser noise make them differ). Each case is paired with its twin
# (no deviation) and with no communication.
name: deviations_unicycle
base: ../experiment1_unicycle.yaml
sweep: case
set:
  duration: 100
  gains.observer: 2.0
grid:
  seed: [1, 2]
cases:
  - {label: bias-0.5-0.5, set: {faults: [{at: 50, kind: bias, robot: 2, duration: 30, velocity: [0.03, 0.0]}], gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: bias-0.1-1.0, set: {faults: [{at: 50, kind: bias, robot: 2, duration: 30, velocity: [0.03, 0.0]}], gains.centroid: 0.1, gains.formation: 1.0}}
  - {label: slip-0.5-0.5, set: {faults: [{at: 50, kind: slip, robot: 2, duration: 30, factor: 0.3}], gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: slip-0.1-1.0, set: {faults: [{at: 50, kind: slip, robot: 2, duration: 30, factor: 0.3}], gains.centroid: 0.1, gains.formation: 1.0}}
  - {label: map-0.5-0.5, set: {faults: [{at: 50, kind: map_offset, robot: 2, duration: 30, shift: [0.15, -0.1]}], gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: map-0.1-1.0, set: {faults: [{at: 50, kind: map_offset, robot: 2, duration: 30, shift: [0.15, -0.1]}], gains.centroid: 0.1, gains.formation: 1.0}}
references:
  twin: {faults: []}
  no-comm: {network: {loss: 1.0}}
  # the twin of no-comm (no fault, no communication): ISE(no-comm) - ISE(no-comm-twin) is
  # what the deviation costs a fleet that does not communicate, to set against what it
  # costs this one (the excess over its twin)
  no-comm-twin: {faults: [], network: {loss: 1.0}}
