# Experiment 2 of the paper (section 7.2) with Khepera III-like unicycles in a 20 m corridor: the centroid moves 20 m along a straight
# line with a trapezoidal profile while the formation blends from a line (robots
# abreast) into a circle; the topology switches with it. Each robot starts with
# the estimate 1_N (x) x_i (its own position replicated).
name: experiment2-unicycle
seed: 2
robots:
  count: 5
  dims: 2
  # GUESS: the paper gives no initial positions; spread across the corridor near the start.
  initial: [[0.6, 0.4], [0.9, 1.2], [1.2, 1.9], [0.7, 2.4], [1.1, 3.0]]
# Paper: "a sample time of approx 300 ms" (section 7).
sample_time: 0.3
# GUESS: not given; the centroid arrives at about 210 s.
duration: 230
# Paper: k_o = 0.6, k_1c = 0.5, k_2c = 0.5 (section 7.1; experiment 2 "as in the previous case").
gains: {observer: 0.6, centroid: 0.5, formation: 0.5}
control: {law: unsaturated}
# Paper: each robot's estimate starts at 1_N (x) x_i (section 7.2).
observer: {initial: own_position}
centroid:
  # Paper: a straight line in an environment "20 m of length". GUESS: the line's 20 m and
  # its position in the corridor.
  path: {kind: line, from: [1.0, 1.7], to: [21.0, 1.7]}
  # Paper: a trapezoidal profile. GUESS: 10 cm/s cruise, 0.02 m/s^2, a 5 s start delay (the
  # paper gives no numbers).
  speed: {cruise: 0.1, accel: 0.02, start: 5}
formation:
  # Paper: "smoothly switch from a linear to a circular shape". GUESS: robots abreast
  # 0.4 m apart, a 0.5 m circle, the blend from 90 s over 30 s (no sizes or times given).
  - {at: 0, shape: {kind: line, spacing: 0.4, axis: y}, heading: path}
  # The circle's corners are assigned so that no two robots cross in the blend: the
  # line's outer robots (0 and 4) take the corners at 252 and 108 deg, the middle one
  # (2) the back (180 deg), robots 1 and 3 the front pair (324 and 36 deg). With robot k
  # at corner k (72 k deg) robots 3 and 4 met in the blend (0.05 mm apart in the
  # reference) and avoidance acted from 98 to 113 s; now the desired positions keep at
  # least 0.37 m apart (tests/robots/test_experiments_paper.py). The paper does not say
  # which robot takes which place: a guess.
  - {at: 90, shape: {kind: circle, radius: 0.5, phase_deg: 180, slots: [1, 2, 0, 3, 4]}, heading: path, blend: 30}
topology:
  # Paper: the topology switches with the formation (its Fig. 7, edges not in the text).
  # GUESS: a bidirectional line, then a directed ring from 105 s (mid-blend).
  - {at: 0, preset: bidirectional_line}
  - {at: 105, preset: ring}
plant:
  model: unicycle
  # GUESS: the corridor's width and walls (the paper: "a larger indoor environment (20 m of
  # length)"); the avoidance distance and the odometry noise are guesses too.
  arena: corridor20
  # GUESS: the robots' initial headings (not given).
  initial_heading_deg: 0
  laser: {period: 0.3}
  localization:
    beam_stride: 2
    # The paper's remark: "scarce localization accuracy (due to the use of an inaccurate map)".
    # GUESS: the size of the map's error (the paper names it, gives no size).
    map_error: {shift: [0.05, -0.03], rotate_deg: 0.5}
record: {estimates: all}
