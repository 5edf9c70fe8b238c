# Robot 2 is killed at 60 s (while the fleet moves) and restarted 10, 20 or 30 s later (its estimate restarts
# from its initialisation), against a run without faults. While it is down its
# out-neighbour gets no estimates and the ring is broken; the table shows how long
# the fleet takes to recover.
name: crash
base: ../experiment1.yaml
sweep: case
grid:
  seed: [1, 2, 3]
cases:
  - {label: no-faults, set: {}}
  - label: restart-70s
    set: {faults: [{at: 60, kind: kill, robot: 2}, {at: 70, kind: restart, robot: 2}]}
  - label: restart-80s
    set: {faults: [{at: 60, kind: kill, robot: 2}, {at: 80, kind: restart, robot: 2}]}
  - label: restart-90s
    set: {faults: [{at: 60, kind: kill, robot: 2}, {at: 90, kind: restart, robot: 2}]}
references:                          # paired runs of the same seed
  twin: {faults: []}                 #   the same mission without the robot fault
  no-comm: {network: {loss: 1.0}}    #   and with no communication at all
