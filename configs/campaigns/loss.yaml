# Bernoulli loss on every link of experiment 1, from none to 90 %, five seeds each.
# The plant is exact here (single integrators that move exactly as commanded); see
# loss_noisy.yaml for the same sweep with disturbed robots.
name: loss
base: ../experiment1.yaml
grid:
  network.loss: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
  seed: [1, 2, 3, 4, 5]
sweep: network.loss
references:                          # paired runs of the same seed
  twin: {network: {}}                #   the same mission with a perfect network
  no-comm: {network: {loss: 1.0}}    #   and with no communication at all
