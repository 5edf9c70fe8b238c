"""The formation application's mission fields: one ``F(path, type, default, doc, unit)`` line each.

docs/missions.md's field tables are generated from these lines and from runtime/fields.py
(``python -m runtime.docgen``). To add a field, add one line here under its section (with
``when=`` for a field of one variant only, e.g. ``when="model: unicycle"``); the parser's
default must equal the one given here (or use ``Text`` for a computed one).
tests/runtime/test_docs_schema.py fails while a parsed field has no line or a line names a
field no parser reads.
"""

from __future__ import annotations

from runtime import fields as _runtime_fields  # noqa: F401  (topology, network, faults)
from runtime.schema import ALIASES, REQUIRED, Text, doc_section, document
from runtime.schema import Field as F

R = REQUIRED

doc_section("", "Top level", order=0)
document(
    F("name", "name", R, "mission name; run directories are `runs/<name>-<UTC time>`. A name is 1-64 letters, "
      "digits, `.`, `_` or `-`, starting with a letter or digit (so it never leaves `runs/`)"),
    F("app", "string", "formation", "the application: an entry point of group `fleet.apps`, or `module:attr`"),
    F("fleet", "name", Text("`name`"), "fleet id: the namespace of every key on the network (`fleet/<fleet>/...`), "
      "so two fleets never mix; a name as for `name`"),
    F("seed", "integer >= 0", 0, "seeds everything random (noise, incarnation ids in `sim`, faults)"),
    F("robots", "mapping", R, "the team ([`robots`](#robots))"),
    F("sample_time", "number > 0", 0.3, "the period T of every robot's tick; the observer is forward Euler of "
      "eq. 8 over T", "s"),
    F("duration", "number >= `sample_time`", R, "mission length; ticks are at t_k = k T for t_k <= duration", "s"),
    F("gains", "mapping", R, "k_o, k_1c, k_2c ([`gains`](#gains))", "1/s"),
    F("control", "mapping", Text("`{law: unsaturated}`"), "control law ([`control`](#control))"),
    F("observer", "mapping", Text("`{initial: zero}`"), "observer initialisation ([`observer`](#observer))"),
    F("centroid", "mapping", R, "the centroid reference sigma_1d(t) ([`centroid`](#centroid-the-desired-centroid-sigma_1dt))"),
    F("formation", "list, or one mapping", R, "the formation reference sigma_2d(t) "
      "([`formation`](#formation-the-desired-formation-sigma_2dt)); one mapping is a one-entry list"),
    F("topology", "list, or a cycle mapping", Text("`[{at: 0, preset: ring}]`"),
      "the schedule of directed communication graphs ([`topology`](#topology))"),
    F("network", "mapping", Text("`{}`"), "message handling and link faults ([`network`](#network))"),
    F("plant", "mapping", Text("`{model: single_integrator}`"), "the simulated robot ([`plant`](#plant))"),
    F("record", "mapping", Text("`{estimates: all}`"), "what is recorded ([`record`](#record))"),
    F("faults", "list", Text("`[]`"), "scheduled robot faults: kill, restart, stall, block, clock offset "
      "([`faults`](#faults))"),
    F("allow_large", "true or false", False, "accept a run beyond the size bounds (more than 1000000 ticks, a "
      "recording estimated above 1 GB, more than 200 robot processes of `fleet run` on one host; see "
      "[Bounds](#bounds)); `fleet check` then warns of the ticks and the recording"),
)

doc_section("robots", "`robots:`", order=10)
document(
    F("robots.count", "integer in [1, 1000]", R, "N, the number of robots; ids are 0..N-1 and order sigma_2 (eq. 5). "
      "Every robot estimates the whole team, so `fleet sim` holds N x N x n values and `fleet check` builds N x N "
      "matrices; 1000 is the largest N measured (docs/benchmarks.md; `fleet check` of a ring takes about 4 s "
      "there, 70 s at N = 2000). `fleet run` on one 2-core machine holds its timing up to 100-150 robots, and "
      "starts at most 200 robot processes on one host (split a larger fleet over hosts with `--only`) unless "
      "`allow_large: true`"),
    F("robots.dims", "2 or 3", 2, "n, the dimension of each robot's position"),
    F("robots.initial", "list of N n-vectors, or a grid mapping", Text("a grid at the origin, spacing 0.3 m"),
      "initial positions: one n-vector per robot in id order, or a grid (below)", "m"),
    F("robots.initial.kind", "`grid`", R, "robot k at origin + spacing (k mod columns, k div columns)", when="a grid"),
    F("robots.initial.origin", "n-vector", Text("the origin"), "position of robot 0", "m", when="a grid"),
    F("robots.initial.spacing", "number > 0", R, "distance between neighbours of the grid", "m", when="a grid"),
    F("robots.initial.columns", "integer >= 1", Text("ceil(sqrt(N))"), "robots per row", when="a grid"),
)

doc_section("gains", "`gains:`", order=20)
document(
    F("gains.observer", "number > 0", R, "k_o of eq. 8", "1/s"),
    F("gains.centroid", "number > 0", R, "k_1c of eq. 19 / 34 / 46", "1/s"),
    F("gains.formation", "number > 0", R, "k_2c of eq. 20 / 35 / 46", "1/s"),
)

doc_section("control", "`control:`", order=30)
document(
    F("control.law", "`unsaturated` \\| `saturated` \\| `scaled`", "unsaturated", "`unsaturated`: eq. 18-20; "
      "`saturated`: eq. 33-35 (component-wise tanh of the task errors); `scaled`: the experiments' law eq. 46 "
      "with scale factors sf1, sf2"),
    F("control.max_speed", "number > 0", Text("required for `scaled`, not allowed otherwise"),
      "the global bound on every robot's speed \\|\\|u_i\\|\\|", "m/s"),
    F("control.scale", "[sf1, sf2], positive", Text("computed"), "`scaled` only: the scale factors of eq. 46. By "
      "default the largest total s = sf1 + sf2 for which the bound of eq. 46 keeps \\|\\|u_i\\|\\| <= `max_speed` "
      "at every tick, given the reference's feedforward, split equally (sf1 = sf2 = s / 2). A mission whose "
      "feedforward alone reaches `max_speed` is rejected", "m/s"),
)

doc_section("observer", "`observer:`", order=40)
document(
    F("observer.initial", "`zero` \\| `own_position`", "zero", "^i x_hat(0): zeros (experiment 1: large initial "
      "errors on purpose) or 1_N (x) x_i, the robot's own position replicated (experiment 2)"),
)

doc_section("centroid", "`centroid:`", order=50)
document(
    F("centroid.path", "mapping, or a list of pieces", R, "the path, parametrised by arc length; a list of pieces "
      "is travelled one after the other (below)"),
    F("centroid.path.kind", "`polyline` \\| `arc` \\| `line` \\| `helix`", "polyline", "shape of the path (of a piece)"),
    F("centroid.path.waypoints", "list of n-vectors, at least 1", R, "points visited in order; consecutive "
      "waypoints must differ; a single waypoint is a stationary centroid (then `speed` may be left out)", "m",
      when="kind: polyline"),
    F("centroid.path.corner_radius", "number >= 0", 0, "each interior corner is replaced by a circular arc of this "
      "radius, tangent to both segments at r tan(alpha/2) from the waypoint (alpha = turning angle), so the path "
      "is C1; `0` keeps sharp corners. If the arcs do not fit on a segment the error names the waypoint(s) and "
      "the largest radius that fits; a corner where the path turns back on itself cannot be rounded. For n = 3 "
      "each arc lies in the plane of its two segments", "m", when="kind: polyline"),
    F("centroid.path.center", "n-vector", R, "center of the circle (the arc lies in the xy plane, at the center's "
      "height when n = 3)", "m", when="kind: arc"),
    F("centroid.path.radius", "number > 0", R, "{f}", "m", when="kind: arc"),
    F("centroid.path.start_deg", "number", 0, "angle of the start point seen from the center, from the x axis",
      "deg", when="kind: arc or helix"),
    F("centroid.path.sweep_deg", "number != 0", R, "angle travelled; positive is counter-clockwise; more than 360 "
      "makes several laps", "deg", when="kind: arc or helix"),
    F("centroid.path.pitch", "number", R, "height climbed per full turn (negative descends), about the vertical "
      "axis through `center`, from the center's height; n = 3 only", "m", when="kind: helix"),
    F("centroid.path.from", "n-vector", R, "start point", "m", when="kind: line"),
    F("centroid.path.to", "n-vector, != `from`", R, "end point", "m", when="kind: line"),
    F("centroid.speed", "mapping", Text("required, unless the path is a single waypoint"),
      "the speed profile along the path"),
    F("centroid.speed.cruise", "number > 0", R, "cruise speed along the path", "m/s"),
    F("centroid.speed.accel", "number > 0 or `null`", None, "acceleration and deceleration of the trapezoidal "
      "profile; when the path is shorter than cruise^2/accel the profile is triangular with peak "
      "sqrt(accel * length). `null`: start and stop at cruise speed instantly (the speed steps, so "
      "d sigma_1d/dt jumps at the start and the end)", "m/s^2"),
    F("centroid.speed.start", "number >= 0", 0, "mission time at which the centroid leaves the first point", "s"),
)

# A path of several pieces: each piece has the fields of a one-piece path.
ALIASES["centroid.path[]"] = "centroid.path"
# ``formation:`` given as one mapping is read as its only entry.
ALIASES["formation"] = "formation[]"
doc_section("formation[]", "`formation[k]`", order=60)
document(
    F("formation[].at", "number >= 0", Text("`0` for the first entry, required after"), "mission time the entry "
      "takes over; the first entry must start at 0 and times must increase", "s"),
    F("formation[].shape", "mapping", R, "the formation shape: body-frame offsets (below)"),
    F("formation[].heading", "`path` or number", 0, "`path`: the body x axis follows the direction of the path "
      "tangent projected on the xy plane, turning at d theta/dt = (d theta/ds) * ds/dt (the signed curvature "
      "times the speed when n = 2); a number: fixed heading from the world x axis, counter-clockwise", "deg"),
    F("formation[].blend", "number >= 0", 0, "duration of the blend from the previous entry, starting at `at`; "
      "`0` switches instantly (sigma_2d steps). The blend must end by the next entry's `at`; the first entry has "
      "nothing to blend from", "s"),
    F("formation[].shape.kind", "`line` \\| `v` \\| `circle` \\| `offsets`", R, "which shape"),
    F("formation[].shape.spacing", "number > 0", R, "distance between consecutive robots", "m", when="kind: line"),
    F("formation[].shape.axis", "`x` \\| `y`", "y", "body axis the line lies along: `y` is side by side (across "
      "the heading), `x` is one behind the other (along the heading)", when="kind: line"),
    F("formation[].shape.spacing", "number > 0", R, "distance between consecutive robots along an arm", "m",
      when="kind: v"),
    F("formation[].shape.angle_deg", "number in (0, 180]", R, "opening angle between the two arms; each arm makes "
      "angle_deg/2 with the body -x axis", "deg", when="kind: v"),
    F("formation[].shape.radius", "number > 0", R, "distance of every robot from the centre (a regular polygon)",
      "m", when="kind: circle"),
    F("formation[].shape.phase_deg", "number", 0, "angle of corner 0 from the body x axis", "deg",
      when="kind: circle"),
    F("formation[].shape.slots", "permutation of 0..N-1", Text("robot k at corner k"), "the corner each robot "
      "takes (robot k at phase_deg + 360 slots[k] / N): choose it so that robots do not cross while blending in "
      "from another shape", when="kind: circle"),
    F("formation[].shape.offsets", "list of exactly N n-vectors", R, "body-frame position of each robot, in id "
      "order; re-centred to zero mean (only relative positions matter), so adding a constant to all of them "
      "changes nothing; no two may be equal", "m", when="kind: offsets"),
)

doc_section("plant", "`plant:`", order=110)
U = "model: unicycle"
S = "model: single_integrator"
document(
    F("plant.model", "`single_integrator` \\| `unicycle`", "single_integrator", "the simulated robot: "
      "`single_integrator` is x_dot = u (eq. 1), integrated exactly over each held command; `unicycle` is a "
      "Khepera III with laser, EKF localization and avoidance ([plants.md](plants.md)); the other fields depend "
      "on it"),
    F("plant.localization_noise", "number >= 0", 0, "sigma of Gaussian noise on each measured position component",
      "m", when=S),
    F("plant.velocity_noise", "number >= 0", 0, "sigma of a Gaussian velocity disturbance held over each command",
      "m/s", when=S),
    F("plant.arena", "`room1` \\| `corridor20`", R, "the arena: walls the laser sees and the map it is matched "
      "against ([plants.md](plants.md)); robots.dims must be 2", when=U),
    F("plant.initial_heading_deg", "number, or a list of N", 90, "initial heading of every robot / of each robot, "
      "from +x counter-clockwise", "deg", when=U),
    F("plant.localization", "mapping", Text("`{}`: the defaults below"), "the EKF localization", when=U),
    F("plant.localization.noise", "number >= 0", 0, "sigma of extra white noise added to each reported estimate "
      "(a stress knob; the EKF's own error is already there)", "m", when=U),
    F("plant.localization.initial_error", "number >= 0", 0.02, "sigma of the initial estimate's position error "
      "(drawn once; also the initial covariance)", "m", when=U),
    F("plant.localization.initial_heading_error_deg", "number in [0, 180]", 2, "sigma of the initial heading "
      "error", "deg", when=U),
    F("plant.localization.map_error", "mapping", Text("absent (the exact map)"), "the map the robots believe: the "
      "arena rotated by `rotate_deg` about its centre, then shifted by `shift`", when=U),
    F("plant.localization.map_error.shift", "2-vector", [0, 0], "shift of the believed map", "m", when=U),
    F("plant.localization.map_error.rotate_deg", "number in [-180, 180]", 0, "rotation of the believed map about "
      "the arena's centre", "deg", when=U),
    F("plant.localization.beam_stride", "integer in [1, 16]", 1, "simulate and use every k-th laser beam only "
      "(same field of view): faster, less accurate ([plants.md](plants.md))", when=U),
    F("plant.localization.min_travel", "number >= 0", 0.002, "an EKF correction waits until the wheels have "
      "travelled this far (both wheels summed) since the last one, as AMCL's `update_min_d`: a robot that has "
      "not moved learns nothing new from the same view", "m", when=U),
    F("plant.laser", "mapping", Text("`{}`: the defaults below"), "the laser (a Hokuyo URG-04LX)", when=U),
    F("plant.laser.period", "number >= 0.01", 0.1, "time between scans (simulated time); the plant scans at most "
      "once per 10 ms integration step", "s", when=U),
    F("plant.laser.noise_scale", "number >= 0", 1, "multiplies the range noise model", when=U),
    F("plant.avoidance", "mapping, `true` or `false`", True, "reactive collision avoidance: `false` turns it off, "
      "`true` takes the defaults", when=U),
    F("plant.avoidance.distance", "number > 0", 0.10, "activation clearance from the robot's edge", "m", when=U),
    F("plant.avoidance.gain", "number >= 0", 0.2, "largest push away from an obstacle", "m/s", when=U),
    F("plant.odometry", "mapping", Text("`{}`: the defaults below"), "wheel odometry errors", when=U),
    F("plant.odometry.noise", "number >= 0", 0.005, "sigma of a wheel's travelled-distance error after 1 m "
      "(random walk: grows with the square root of the distance)", "m per sqrt(m)", when=U),
    F("plant.odometry.slip", "number in [0, 0.5]", 0.005, "sigma of each wheel's fixed scale error (tyre "
      "compression, steady slip), drawn once per robot", when=U),
)

doc_section("record", "`record:`", order=120)
document(
    F("record.estimates", "`all` \\| `own` \\| `none`", "all", "`all`: every robot's full estimate (N*n values) "
      "each tick in `/robot/<i>/state.estimate`; `own`: `estimate` is null and only the robot's estimate of itself "
      "(`own_estimate`, n values) is kept; `none`: both are null. Every error norm is recorded in all cases. Full "
      "estimates cost O(N^2) per tick: use `own` for large fleets"),
)
