"""The runtime's mission fields (topology, network, faults): one ``F(path, type, default, doc, unit)`` line each.

docs/missions.md's field tables are generated from these lines and from the application's
own (robots/fields.py for the formation app): ``python -m runtime.docgen``. To add a field,
add one line under its section; the parser's default must equal the one given here (or use
``Text`` for a computed one). tests/runtime/test_docs_schema.py fails while a parsed field
has no line or a line names a field no parser reads.
"""

from __future__ import annotations

from runtime.schema import ALIASES, REQUIRED, Text, doc_section, document
from runtime.schema import Field as F

R = REQUIRED

# A cycle's entries are graphs as topology[k] (the cycle is expanded before it is read).
ALIASES["topology.cycle[]"] = "topology[]"
doc_section("topology", "`topology:` as a cycle", order=70)
document(
    F("topology.cycle", "list of graphs", R, "graphs (each `{edges | preset | proximity}`, as `topology[k]` "
      "without `at`) repeated in order over the whole mission"),
    F("topology.every", "number > 0", R, "time each graph of the cycle is in force", "s"),
)

doc_section("topology[]", "`topology[k]`", order=71)
document(
    F("topology[].at", "number >= 0", Text("`0` for the first, required after"), "switch time; the first graph "
      "starts at 0, times increase", "s"),
    F("topology[].edges", "list of `[j, i]`", Text("one of `edges`, `preset`, `proximity`"), "explicit directed "
      "edges, j sends to i; no self-loops, no edge twice, robots must exist"),
    F("topology[].preset", "`ring` \\| `reverse_ring` \\| `bidirectional_line` \\| `complete`",
      Text("one of `edges`, `preset`, `proximity`"), "`ring`: k sends to k+1 (mod N); `reverse_ring`: k+1 sends "
      "to k; `bidirectional_line`: k and k+1 exchange; `complete`: everyone sends to everyone"),
    F("topology[].proximity", "mapping", Text("one of `edges`, `preset`, `proximity`"), "a graph that depends on "
      "the motion: j sends to i while the two robots are closer than `range`"),
    F("topology[].proximity.range", "number > 0", R, "communication range, from the robots' true positions at "
      "the end of the previous tick", "m"),
)

doc_section("network", "`network:`", order=80)
document(
    F("network.max_age", "number > 0", Text("`3 * sample_time`"), "an in-neighbour's estimate older than this "
      "(now minus the mission time it refers to) is not used", "s"),
    F("network.link_timeout", "number > 0 or `null`", None, "a robot that has had no fresh estimate from any "
      "in-neighbour for longer than this stops (zero velocity) until one arrives again, instead of driving on "
      "stale estimates; recorded as `safe_stop` on `/robot/<i>/link`. `null`: never", "s"),
    F("network.min_usable_ratio", "number in [0, 1] or `null`", None, "`fleet run` fails a run (exit 1) in which a "
      "link was usable on fewer than this fraction of its due ticks ([reliability.md](reliability.md)). `null`: "
      "0.5, or no threshold when the mission injects network faults"),
    F("network.loss", "number in [0, 1]", 0, "Bernoulli loss probability of each message, on every link"),
    F("network.duplicate", "number in [0, 1]", 0, "probability that a delivered message arrives a second time "
      "(with its own delay)"),
    F("network.burst", "mapping or `null`", Text("none"), "Gilbert-Elliott burst loss on every link, in addition "
      "to `loss`: a good/bad Markov chain per link stepping once per message, starting good"),
    F("network.burst.p_gb", "number in [0, 1]", R, "per-message probability good -> bad"),
    F("network.burst.p_bg", "number in [0, 1]", R, "per-message probability bad -> good (bursts last 1/p_bg "
      "messages on average)"),
    F("network.burst.loss_good", "number in [0, 1]", 0, "loss probability in the good state"),
    F("network.burst.loss_bad", "number in [0, 1]", 1, "loss probability in the bad state"),
    F("network.delay", "mapping or `null`", Text("none"), "transport delay of each message on every link: held "
      "until the receiver's clock reaches sent + delay; a spread wider than `sample_time` reorders messages"),
    F("network.delay.mean", "number >= 0", R, "mean (or fixed part) of the delay", "s"),
    F("network.delay.jitter", "number >= 0", 0, "spread: half-width (`uniform`), sigma (`normal`) or the tail's "
      "mean (`exponential`)", "s"),
    F("network.delay.dist", "`uniform` \\| `normal` \\| `exponential`", "uniform", "`uniform`: on [max(0, mean - "
      "jitter), mean + jitter]; `normal`: N(mean, jitter^2) truncated at 0; `exponential`: mean + Exp(jitter)"),
    F("network.links", "list of overrides", Text("`[]`"), "link faults on some links or in a time window "
      "([`network.links[k]`](#networklinksk)); at most 1000"),
    F("network.partitions", "list of partitions", Text("`[]`"), "groups of robots cut apart in a time window "
      "([`network.partitions[k]`](#networkpartitionsk)); at most 1000"),
)

# An override's burst and delay read as the fleet-wide ones.
ALIASES["network.links[].burst"] = "network.burst"
ALIASES["network.links[].delay"] = "network.delay"
INHERITED = Text("the fleet-wide value")
doc_section("network.links[]", "`network.links[k]`", order=81, intro=(
    "An override of the fleet-wide link faults: on its `edges` (default: every link), during its `window` "
    "(default: all the mission), each message sent on such a link uses the override's fields; a field it does "
    "not give keeps the fleet-wide value (not an earlier override's). `burst` and `delay` are replaced as a "
    "whole; `burst: null` or `delay: null` switches an inherited one off. When several overrides apply, the "
    "last one in the list wins. Every edge must be in a graph of the mission's `topology` (unless a graph is "
    "`proximity`): an override of a link that never carries a message is refused.\n\n"
    "```yaml\n"
    "network:\n"
    "  loss: 0.05                                  # every link, all the time\n"
    "  links:\n"
    "    - {edges: [[0, 1], [1, 2]], burst: {p_gb: 0.05, p_bg: 0.2}}   # two links, all the time\n"
    "    - {window: [40, 60], loss: 0.5}           # every link from 40 s to 60 s\n"
    "    - {edges: [[3, 4]], window: [10, 20], delay: {mean: 0.6}, loss: 0}\n"
    "```"))
document(
    F("network.links[].edges", "non-empty list of `[j, i]`", Text("every link"), "the directed links j -> i the "
      "override applies to; each must be an edge of some topology graph"),
    F("network.links[].window", "`[t0, t1]`, 0 <= t0 < t1", Text("all the mission"), "the override applies to "
      "messages sent at t0 <= t < t1", "s"),
    F("network.links[].loss", "number in [0, 1]", INHERITED, "as `network.loss`"),
    F("network.links[].duplicate", "number in [0, 1]", INHERITED, "as `network.duplicate`"),
    F("network.links[].burst", "mapping or `null`", INHERITED, "as `network.burst` (the same fields)"),
    F("network.links[].delay", "mapping or `null`", INHERITED, "as `network.delay` (the same fields)"),
)

doc_section("network.partitions[]", "`network.partitions[k]`", order=82)
document(
    F("network.partitions[].window", "`[t0, t1]`, 0 <= t0 < t1", R, "the partition holds for messages sent at "
      "t0 <= t < t1", "s"),
    F("network.partitions[].groups", "list of non-empty lists of robot ids", R, "every link between two different "
      "groups is cut; robots in no group form one more group together; a robot is in one group at most"),
)

doc_section("faults[]", "`faults[k]`", order=130)
document(
    F("faults[].kind", "`kill` \\| `restart` \\| `stall` \\| `block` \\| `bias` \\| `slip` \\| `map_offset` "
      "\\| `clock_offset`", R, "what happens (below)"),
    F("faults[].robot", "integer in [0, N)", R, "which robot"),
    F("faults[].at", "number in [0, duration]", Text("required, except for `clock_offset`"), "when", "s"),
    F("faults[].duration", "number > 0", Text("required for `stall`, `block`, `bias`, `slip`, `map_offset`"),
      "how long the process is frozen / the robot is blocked / the deviation acts", "s"),
    F("faults[].velocity", "n-vector", Text("required for `bias`"), "`bias` only: the steady disturbance added "
      "to the robot's motion (a slope, a current, a drive pulling to one side)", "m/s"),
    F("faults[].factor", "number in [0, 1]", Text("required for `slip`"), "`slip` only: the fraction of the "
      "commanded motion the robot covers (its wheels slip)"),
    F("faults[].shift", "n-vector", Text("required for `map_offset`"), "`map_offset` only: the robot localizes "
      "against a map shifted by this much: it believes it is at its true position plus `shift`", "m"),
    F("faults[].offset", "number", Text("required for `clock_offset`"), "`clock_offset` only: the robot's clock is "
      "ahead (> 0) or behind by this much, all mission long", "s"),
)
