# Gilbert-Elliott burst loss against Bernoulli loss of the same mean (10, 20, 30 %),
# bursts of 5 messages on average (p_bg = 0.2, every message lost in the bad state;
# p_gb = p_bg * m / (1 - m) for mean loss m), with disturbed robots as in loss_noisy.yaml.
name: burst
base: ../experiment1.yaml
sweep: case
set:
  plant.velocity_noise: 0.02
  plant.localization_noise: 0.005
grid:
  seed: [1, 2, 3, 4, 5]
cases:
  - {label: bernoulli-0.1, set: {network.loss: 0.1}}
  - {label: burst-0.1, set: {network.burst: {p_gb: 0.0222222, p_bg: 0.2}}}
  - {label: bernoulli-0.2, set: {network.loss: 0.2}}
  - {label: burst-0.2, set: {network.burst: {p_gb: 0.05, p_bg: 0.2}}}
  - {label: bernoulli-0.3, set: {network.loss: 0.3}}
  - {label: burst-0.3, set: {network.burst: {p_gb: 0.0857143, p_bg: 0.2}}}
references:                          # paired runs of the same seed
  twin: {network: {}}                #   the same mission with a perfect network
  no-comm: {network: {loss: 1.0}}    #   and with no communication at all
