# A regime where communication matters: unequal gains (k_1c = 0.1 < k_2c = 1.0, so the
# others' estimates enter every robot's command, docs/algorithm.md) and a faster
# observer (k_o = 2); robot 2 is physically blocked from 50 s to 80 s (the
# centroid moves from 37.5 s), so it deviates
# from what the others predict and only its messages tell them where it is. The robots
# are slightly disturbed (5 mm/s velocity noise) so that seeds differ. Each case is
# paired with its twin (the same seed and loss, no block) and with the fleet without
# communication (the same seed, block and noise, every message lost).
name: blocked_unequal
base: ../experiment1.yaml
set:
  duration: 100
  gains: {observer: 2.0, centroid: 0.1, formation: 1.0}
  plant: {model: single_integrator, velocity_noise: 0.005}
  faults: [{at: 50, kind: block, robot: 2, duration: 30}]
grid:
  network.loss: [0.0, 0.3, 0.6, 0.9]
  seed: [1, 2, 3]
sweep: network.loss
references:
  twin: {faults: []}
  no-comm: {network.loss: 1.0}
