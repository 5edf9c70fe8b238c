# How much loss, delay, burst loss, partition and crash the benefit of communication
# takes when a robot deviates: robot 2 pushed by a steady 3 cm/s bias from 50 s to 80 s
# (deviations.yaml), with the gains where communication helps (k_1c = 0.1 < k_2c = 1.0,
# k_o = 2), 5 mm/s velocity noise, 100 s, three seeds. Each case is paired with its twin
# (the same seed and network, no robot fault) and with no communication.
name: deviations_network
base: ../experiment1.yaml
sweep: case
set:
  duration: 100
  gains: {observer: 2.0, centroid: 0.1, formation: 1.0}
  plant: {model: single_integrator, velocity_noise: 0.005}
  faults: [{at: 50, kind: bias, robot: 2, duration: 30, velocity: [0.03, 0.0]}]
grid:
  seed: [1, 2, 3]
cases:
  - {label: perfect, set: {}}
  - {label: loss-0.3, set: {network.loss: 0.3}}
  - {label: loss-0.6, set: {network.loss: 0.6}}
  - {label: loss-0.9, set: {network.loss: 0.9}}
  - {label: delay-0.3, set: {network.delay: {mean: 0.3, jitter: 0.05}}}
  - {label: delay-0.6, set: {network.delay: {mean: 0.6, jitter: 0.05}}}
  - {label: delay-1.2, set: {network.delay: {mean: 1.2, jitter: 0.05}}}
  - {label: burst-0.3, set: {network.burst: {p_gb: 0.0857143, p_bg: 0.2}}}
  - {label: burst-0.6, set: {network.burst: {p_gb: 0.3, p_bg: 0.2}}}
  # robot 2 cut off from the others while it deviates
  - {label: partition-2, set: {network.partitions: [{window: [50, 80], groups: [[2], [0, 1, 3, 4]]}]}}
  # robot 0 (robot 2's in-neighbour in the first ring) crashes at 55 s and restarts at 65 s
  # from zero estimates; its twin has neither the crash nor the bias
  - label: crash-0
    set: {faults: [{at: 50, kind: bias, robot: 2, duration: 30, velocity: [0.03, 0.0]}, {at: 55, kind: kill, robot: 0}, {at: 65, kind: restart, robot: 0}]}
references:
  twin: {faults: []}
  no-comm: {network: {loss: 1.0}}
  # the twin of no-comm (no fault, no communication): ISE(no-comm) - ISE(no-comm-twin) is
  # what the deviation costs a fleet that does not communicate, to set against what it
  # costs this one (the excess over its twin)
  no-comm-twin: {faults: [], network: {loss: 1.0}}
