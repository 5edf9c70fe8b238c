# Experiment 1 of the paper (section 7.1), unsaturated law (eq. 18-20).
# Five robots, the centroid follows a U path from [1.4, 1.4] to [2.8, 1.4] (about 5 m)
# with a trapezoidal profile at 5 cm/s; a V formation turns with the path; the
# directed ring switches to the reverse ring at 57 s; estimates start at zero.
name: experiment1
seed: 1
robots:
  count: 5
  dims: 2
  # GUESS: the paper gives no initial positions; scattered around the start of the path,
  # 0.3-0.5 m away, so that the initial transient is visible as in its Fig. 3-5.
  initial: [[0.9, 1.0], [1.2, 0.8], [1.6, 0.9], [1.9, 1.2], [1.3, 1.7]]
# Paper: "a sample time of approx 300 ms" (section 7).
sample_time: 0.3
# GUESS: not given; the centroid arrives at about 100 s, then 30 s at rest.
duration: 130
# Paper: k_o = 0.6, k_1c = 0.5, k_2c = 0.5 (section 7.1; experiment 2 "as in the previous case").
gains: {observer: 0.6, centroid: 0.5, formation: 0.5}
control: {law: unsaturated}
# Paper: the estimates start at zero (section 7.1).
observer: {initial: zero}
centroid:
  # Paper: a U from [1.4, 1.4] to [2.8, 1.4], "about 5 m". GUESS: the two waypoints
  # [1.4, 3.2], [2.8, 3.2] (5.0 m of segments) and the 0.3 m corner arcs; the paper's
  # curves take 70-110 s, ours 32-42 s and 58-67 s.
  path: {waypoints: [[1.4, 1.4], [1.4, 3.2], [2.8, 3.2], [2.8, 1.4]], corner_radius: 0.3}
  # Paper: trapezoidal, 5 cm/s cruise. GUESS: the acceleration 0.01 m/s^2 (5 s ramps) and
  # no start delay (speed.start 0): the paper gives neither.
  speed: {cruise: 0.05, accel: 0.01}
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
