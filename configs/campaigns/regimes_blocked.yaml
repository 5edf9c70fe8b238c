# When does communication help? Robot 2 blocked from 50 s to 80 s (it deviates from
# what the others predict) under each control law and pair of gains, with the paper's
# observer gain and a faster one. 5 mm/s velocity noise so that seeds differ; 100 s.
# The scaled law has the bound and factors of configs/experiment1_saturated.yaml.
# Each case is paired with its twin (the same seed, no block) and with no communication
# (the same seed and block, every message lost).
name: regimes_blocked
base: ../experiment1.yaml
sweep: case
set:
  duration: 100
  plant: {model: single_integrator, velocity_noise: 0.005}
  faults: [{at: 50, kind: block, robot: 2, duration: 30}]
grid:
  gains.observer: [0.6, 2.0]
  seed: [1, 2]
cases:
  - {label: unsat-0.5-0.5, set: {control: {law: unsaturated}, gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: unsat-0.1-1.0, set: {control: {law: unsaturated}, gains.centroid: 0.1, gains.formation: 1.0}}
  - {label: unsat-1.0-0.1, set: {control: {law: unsaturated}, gains.centroid: 1.0, gains.formation: 0.1}}
  - {label: sat-0.5-0.5, set: {control: {law: saturated}, gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: sat-0.1-1.0, set: {control: {law: saturated}, gains.centroid: 0.1, gains.formation: 1.0}}
  - {label: sat-1.0-0.1, set: {control: {law: saturated}, gains.centroid: 1.0, gains.formation: 0.1}}
  - {label: scaled-0.5-0.5, set: {control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, gains.centroid: 0.5, gains.formation: 0.5}}
  - {label: scaled-0.1-1.0, set: {control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, gains.centroid: 0.1, gains.formation: 1.0}}
  - {label: scaled-1.0-0.1, set: {control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, gains.centroid: 1.0, gains.formation: 0.1}}
references:
  twin: {faults: []}
  no-comm: {network: {loss: 1.0}}
