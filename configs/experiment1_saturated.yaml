# Experiment 1 of the paper (section 7.1), saturated with the experiments' scaled law (eq. 46):
# every input stays below 25 cm/s.
# Five robots, the centroid follows a U path from [1.4, 1.4] to [2.8, 1.4] (about 5 m)
# with a trapezoidal profile at 5 cm/s; a V formation turns with the path; the
# directed ring switches to the reverse ring at 57 s; estimates start at zero.
name: experiment1-saturated
seed: 1
robots:
  count: 5
  dims: 2
  # GUESS: the paper gives no initial positions; scattered around the start of the path,
  # 0.3-0.5 m away, so that the initial transient is visible as in its Fig. 3-5.
  initial: [[0.9, 1.0], [1.2, 0.8], [1.6, 0.9], [1.9, 1.2], [1.3, 1.7]]
# Paper: "a sample time of approx 300 ms" (section 7).
sample_time: 0.3
# GUESS: not given; the centroid arrives at 142.5 s, then 27.5 s at rest.
duration: 170
# Paper: k_o = 0.6, k_1c = 0.5, k_2c = 0.5 (section 7.1; experiment 2 "as in the previous case").
gains: {observer: 0.6, centroid: 0.5, formation: 0.5}
# Eq. 46's scale factors "saturate the control input to the global maximum value of
# 25 cm/s" (section 7.1); the paper gives no values. GUESS: sf1 = sf2 = 0.12 m/s, the
# largest equal factors (in steps of 0.005 m/s) with which this mission's inputs reach
# 25 cm/s and never exceed it: they peak at 0.249 m/s at the start, where the errors are
# large and the reference is at rest (0.125 m/s would give 0.257 m/s). They do not
# guarantee the bound whatever the estimates: `fleet check` gives the worst case
# (0.42 m/s, with the feedforward of the semicircle); the summary counts the ticks above
# 25 cm/s. Without `scale` the loader would pick the factors that guarantee it at every
# tick (0.0597 m/s), and the inputs would peak at 0.141 m/s.
control: {law: scaled, max_speed: 0.25, scale: [0.12, 0.12]}
# Paper: the estimates start at zero (section 7.1).
observer: {initial: zero}
centroid:
  # Paper: a U from [1.4, 1.4] to [2.8, 1.4], "about 5 m", and "in the interval 70-110 s
  # the robots follow circular paths". GUESS: straight up 1.4 m, a semicircle of radius
  # 0.7 m (2.2 m: the distance between the two ends is its diameter), straight down 1.4 m:
  # 5.0 m in all; at 5 cm/s the semicircle takes 44 s, here 68-112 s around the paper's 70-110 s.
  path:
    - {kind: line, from: [1.4, 1.4], to: [1.4, 2.8]}
    - {kind: arc, center: [2.1, 2.8], radius: 0.7, start_deg: 180, sweep_deg: -180}
    - {kind: line, to: [2.8, 1.4]}
  # Paper: trapezoidal, 5 cm/s cruise. GUESS: the acceleration 0.01 m/s^2 (5 s ramps) and
  # the start at 37.5 s (neither is given): the robots first gather and the observers
  # converge from their zero estimates with the centroid at rest, and the semicircle
  # then falls on the paper's 70-110 s.
  speed: {cruise: 0.05, accel: 0.01, start: 37.5}
formation:
  # Paper: a V that turns with the path. GUESS: 0.3 m between neighbours and a 90 deg
  # opening (the paper gives no size); robot 2 at the tip.
  - {at: 0, shape: {kind: v, spacing: 0.3, angle_deg: 90}, heading: path}
topology:
  # Paper: directed graphs switching at 57 s (its Fig. 2, [0, 57] s and [57, 80] s). GUESS:
  # a directed ring and its reverse (the figure's edges are not in the text); the reverse
  # ring is kept to the end.
  - {at: 0, edges: [[0, 1], [1, 2], [2, 3], [3, 4], [4, 0]]}
  - {at: 57, preset: reverse_ring}
plant: {model: single_integrator}
record: {estimates: all}
