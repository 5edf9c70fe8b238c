# When does communication help with a robot that deviates from what the others predict?
# Robot 2 deviates from 50 s to 80 s, while the fleet moves (the centroid leaves at
# 37.5 s), in one of three ways (runtime/robotfaults.py):
#   bias:       a steady push of 3 cm/s along +x (a slope, a current, a drive pulling to one side);
#   slip:       its wheels slip: it covers 30 % of the motion it commands;
#   map_offset: it localizes against a map shifted by (15, -10) cm: it believes it is elsewhere;
# under each law and pair of gains where the others' estimates can enter the command
# (docs/algorithm.md), with the paper's observer gain and a faster one. 5 mm/s velocity
# noise so that seeds differ; 100 s. Each case is paired with its twin (the same seed,
# no deviation) and with no communication (the same seed and deviation, every message lost).
name: deviations
base: ../experiment1.yaml
sweep: case
set:
  duration: 100
  plant: {model: single_integrator, velocity_noise: 0.005}
grid:
  gains.observer: [0.6, 2.0]
  seed: [1, 2, 3]
cases:
  - {label: bias-unsat-0.5-0.5, set: {faults: [{at: 50, kind: bias, robot: 2, duration: 30, velocity: [0.03, 0.0]}], control: {law: unsaturated}, gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: bias-unsat-0.1-1.0, set: {faults: [{at: 50, kind: bias, robot: 2, duration: 30, velocity: [0.03, 0.0]}], control: {law: unsaturated}, gains.centroid: 0.1, gains.formation: 1.0}}
  - {label: bias-unsat-1.0-0.1, set: {faults: [{at: 50, kind: bias, robot: 2, duration: 30, velocity: [0.03, 0.0]}], control: {law: unsaturated}, gains.centroid: 1.0, gains.formation: 0.1}}
  - {label: bias-scaled-0.5-0.5, set: {faults: [{at: 50, kind: bias, robot: 2, duration: 30, velocity: [0.03, 0.0]}], control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: bias-scaled-0.1-1.0, set: {faults: [{at: 50, kind: bias, robot: 2, duration: 30, velocity: [0.03, 0.0]}], control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, gains.centroid: 0.1, gains.formation: 1.0}}
  - {label: slip-unsat-0.5-0.5, set: {faults: [{at: 50, kind: slip, robot: 2, duration: 30, factor: 0.3}], control: {law: unsaturated}, gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: slip-unsat-0.1-1.0, set: {faults: [{at: 50, kind: slip, robot: 2, duration: 30, factor: 0.3}], control: {law: unsaturated}, gains.centroid: 0.1, gains.formation: 1.0}}
  - {label: slip-unsat-1.0-0.1, set: {faults: [{at: 50, kind: slip, robot: 2, duration: 30, factor: 0.3}], control: {law: unsaturated}, gains.centroid: 1.0, gains.formation: 0.1}}
  - {label: slip-scaled-0.5-0.5, set: {faults: [{at: 50, kind: slip, robot: 2, duration: 30, factor: 0.3}], control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: slip-scaled-0.1-1.0, set: {faults: [{at: 50, kind: slip, robot: 2, duration: 30, factor: 0.3}], control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, gains.centroid: 0.1, gains.formation: 1.0}}
  - {label: map-unsat-0.5-0.5, set: {faults: [{at: 50, kind: map_offset, robot: 2, duration: 30, shift: [0.15, -0.1]}], control: {law: unsaturated}, gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: map-unsat-0.1-1.0, set: {faults: [{at: 50, kind: map_offset, robot: 2, duration: 30, shift: [0.15, -0.1]}], control: {law: unsaturated}, gains.centroid: 0.1, gains.formation: 1.0}}
  - {label: map-unsat-1.0-0.1, set: {faults: [{at: 50, kind: map_offset, robot: 2, duration: 30, shift: [0.15, -0.1]}], control: {law: unsaturated}, gains.centroid: 1.0, gains.formation: 0.1}}
  - {label: map-scaled-0.5-0.5, set: {faults: [{at: 50, kind: map_offset, robot: 2, duration: 30, shift: [0.15, -0.1]}], control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: map-scaled-0.1-1.0, set: {faults: [{at: 50, kind: map_offset, robot: 2, duration: 30, shift: [0.15, -0.1]}], control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, gains.centroid: 0.1, gains.formation: 1.0}}
references:
  twin: {faults: []}
  no-comm: {network: {loss: 1.0}}
  # the twin of no-comm (no fault, no communication): ISE(no-comm) - ISE(no-comm-twin) is
  # what the deviation costs a fleet that does not communicate, to set against what it
  # costs this one (the excess over its twin)
  no-comm-twin: {faults: [], network: {loss: 1.0}}
