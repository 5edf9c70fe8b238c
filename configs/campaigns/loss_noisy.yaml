# The loss sweep of loss.yaml with robots that do not move exactly as commanded
# (a 2 cm/s Gaussian velocity disturbance per tick) and 5 mm localization noise:
# the others can only learn where a robot really is through communication.
name: loss-noisy
base: ../experiment1.yaml
set:
  plant.velocity_noise: 0.02
  plant.localization_noise: 0.005
grid:
  network.loss: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
  seed: [1, 2, 3, 4, 5]
sweep: network.loss
references:                          # paired runs of the same seed
  twin: {network: {}}                #   the same mission with a perfect network
  no-comm: {network: {loss: 1.0}}    #   and with no communication at all
