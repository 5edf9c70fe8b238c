# Experiment 1 with unicycles (configs/experiment1_unicycle.yaml): unsaturated and
# saturated (eq. 46) laws, at the paper's 5 cm/s cruise speed and at the faster 10 and
# 15 cm/s it also reports ("at the expense of higher task and state estimation errors").
# The saturated runs keep the same scale factors at every speed (sf1 = sf2 = 0.0884 m/s,
# the saturated terms together within the paper's 25 cm/s, as configs/experiment1_saturated.yaml),
# so only the speed changes. Turning the V in the 0.3 m corners at 10 or 15 cm/s needs up
# to 0.24 or 0.36 m/s of feedforward for its outer robots: there the input exceeds 25 cm/s
# and the summary counts the ticks (bound_exceeded_ticks). docs/experiments.md tabulates
# the results, over the same part of the path at every speed.
name: experiment1-unicycle
base: ../experiment1_unicycle.yaml
sweep: case
cases:
  - {label: unsaturated-0.05, set: {control: {law: unsaturated}, centroid.speed.cruise: 0.05}}
  - {label: unsaturated-0.10, set: {control: {law: unsaturated}, centroid.speed.cruise: 0.10}}
  - {label: unsaturated-0.15, set: {control: {law: unsaturated}, centroid.speed.cruise: 0.15}}
  - {label: saturated-0.05, set: {control: {law: scaled, max_speed: 0.25, scale: [0.0884, 0.0884]}, centroid.speed.cruise: 0.05}}
  - {label: saturated-0.10, set: {control: {law: scaled, max_speed: 0.25, scale: [0.0884, 0.0884]}, centroid.speed.cruise: 0.10}}
  - {label: saturated-0.15, set: {control: {law: scaled, max_speed: 0.25, scale: [0.0884, 0.0884]}, centroid.speed.cruise: 0.15}}
