# Experiment 1 with unicycles (configs/experiment1_unicycle.yaml): unsaturated and
# saturated (eq. 46) laws, at the paper's 5 cm/s cruise speed and at the faster 10 and
# 15 cm/s it also reports ("at the expense of higher task and state estimation errors").
# The saturated runs keep the same bound and scale factors at every speed (max_speed
# 0.25 m/s, sf1 = sf2 = 0.12 m/s, as configs/experiment1_unicycle_saturated.yaml), so only
# the speed changes. Where the feedforward (the cruise speed, and the V turning on the
# semicircle) adds to the saturated terms the input can exceed 25 cm/s, and the summary
# counts the ticks (bound_exceeded_ticks). docs/experiments.md tabulates
# the results, over the same part of the path at every speed.
name: experiment1-unicycle
base: ../experiment1_unicycle.yaml
sweep: case
cases:
  - {label: unsaturated-0.05, set: {control: {law: unsaturated}, centroid.speed.cruise: 0.05}}
  - {label: unsaturated-0.10, set: {control: {law: unsaturated}, centroid.speed.cruise: 0.10}}
  - {label: unsaturated-0.15, set: {control: {law: unsaturated}, centroid.speed.cruise: 0.15}}
  - {label: saturated-0.05, set: {control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, centroid.speed.cruise: 0.05}}
  - {label: saturated-0.10, set: {control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, centroid.speed.cruise: 0.10}}
  - {label: saturated-0.15, set: {control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}, centroid.speed.cruise: 0.15}}
