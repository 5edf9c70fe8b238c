# How much delay, burst loss and partition the benefit of communication of
# blocked_unequal.yaml takes: the same regime (k_1c = 0.1 < k_2c = 1.0, k_o = 2, robot 2
# blocked from 50 s to 80 s, 5 mm/s velocity noise, 100 s), each case paired with its
# twin (the same seed and network, no block) and with no communication.
name: blocked_unequal_network
base: ../experiment1.yaml
sweep: case
set:
  duration: 100
  gains: {observer: 2.0, centroid: 0.1, formation: 1.0}
  plant: {model: single_integrator, velocity_noise: 0.005}
  faults: [{at: 50, kind: block, robot: 2, duration: 30}]
grid:
  seed: [1, 2, 3]
cases:
  - {label: perfect, set: {}}
  - {label: delay-0.3, set: {network.delay: {mean: 0.3, jitter: 0.05}}}
  - {label: delay-0.6, set: {network.delay: {mean: 0.6, jitter: 0.05}}}
  - {label: delay-1.2, set: {network.delay: {mean: 1.2, jitter: 0.05}}}
  - {label: delay-1.2-max_age-10, set: {network.delay: {mean: 1.2, jitter: 0.05}, network.max_age: 10.0}}
  - {label: burst-0.3, set: {network.burst: {p_gb: 0.0857143, p_bg: 0.2}}}
  - {label: burst-0.6, set: {network.burst: {p_gb: 0.3, p_bg: 0.2}}}
  # robot 2 cut off from the others while it is blocked
  - {label: partition-2, set: {network.partitions: [{window: [50, 80], groups: [[2], [0, 1, 3, 4]]}]}}
references:
  twin: {faults: []}
  no-comm: {network: {loss: 1.0}}
