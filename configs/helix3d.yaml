# A three-dimensional mission (n = 3; the paper's theory holds for any n, its experiments
# are planar): four single integrators whose centroid climbs a helix while they keep a
# regular tetrahedron that turns with the path's heading. Not an experiment of the paper:
# every number here is chosen for the demonstration.
name: helix3d
seed: 3
robots:
  count: 4
  dims: 3
  # Scattered below the start of the helix ([1.5, 0, 0.5]).
  initial: [[1.0, -0.6, 0.0], [2.0, -0.4, 0.2], [1.6, 0.5, 0.1], [1.2, 0.3, 0.8]]
sample_time: 0.3
duration: 180
gains: {observer: 0.6, centroid: 0.5, formation: 0.5}
control: {law: unsaturated}
observer: {initial: zero}
centroid:
  # Two counter-clockwise turns of radius 1.5 m about the vertical axis through
  # [0, 0, 0.5], climbing 0.5 m per turn; the motion starts once the observers have
  # converged (the estimates start at zero).
  path: {kind: helix, center: [0.0, 0.0, 0.5], radius: 1.5, start_deg: 0, sweep_deg: 720, pitch: 0.5}
  speed: {cruise: 0.15, accel: 0.03, start: 20}
formation:
  # A regular tetrahedron of edge 0.6 m (vertices (+-1, +-1, +-1) with an even number
  # of minus signs, scaled by 0.6 / (2 sqrt 2)), its body x axis along the heading.
  - at: 0
    shape:
      kind: offsets
      offsets: [[0.2121, 0.2121, 0.2121], [0.2121, -0.2121, -0.2121],
                [-0.2121, 0.2121, -0.2121], [-0.2121, -0.2121, 0.2121]]
    heading: path
topology:
  - {at: 0, preset: ring}
plant: {model: single_integrator}
record: {estimates: all}
