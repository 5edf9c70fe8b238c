# Robot 2 is physically blocked for 30 s (50-80 s, on the way up and into the semicircle) (its process runs and publishes; its wheels do
# not move it) under increasing loss, with the paper's observer gain and a faster one.
# Only communication tells the others where robot 2 really is.
name: blocked
base: ../experiment1.yaml
set:
  faults: [{at: 50, kind: block, robot: 2, duration: 30}]
grid:
  network.loss: [0.0, 0.3, 0.6, 0.9, 1.0]
  gains.observer: [0.6, 2.0]
sweep: network.loss
references:                          # paired runs of the same seed
  twin: {faults: []}                 #   the same mission without the robot fault
  no-comm: {network.loss: 1.0}       #   and with no communication at all
