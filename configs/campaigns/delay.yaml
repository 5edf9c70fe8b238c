# Delay on every link of experiment 1 (uniform jitter of +-0.05 s around the mean),
# with the default staleness bound (network.max_age = 3 T = 0.9 s: estimates older
# than that are not used) and with a bound so loose that every delayed estimate is used.
name: delay
base: ../experiment1.yaml
set:
  network.delay.jitter: 0.05
grid:
  network.delay.mean: [0.0, 0.15, 0.3, 0.6, 1.2, 2.4, 4.8]
  network.max_age: [0.9, 10.0]
  seed: [1, 2]
sweep: network.delay.mean
references:                          # paired runs of the same seed
  twin: {network: {}}                #   the same mission with a perfect network
  no-comm: {network: {loss: 1.0}}    #   and with no communication at all
