"""Bad mission input: exit 2 and one line naming the field, with bounded resources.

Inputs that used to cost unbounded memory, disk or time run ``runtime.cli.main`` in a
child process under ``RLIMIT_AS`` (address space) and ``RLIMIT_FSIZE`` (largest file
written): the bound on resources is those limits, not a clock. The child's timeout only
keeps a regression from hanging the suite (it fails the test; it is not the assertion).
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from runtime import missionfile, schema
from runtime.cli import main
from runtime.errors import MissionError
from tests.conftest import CONFIGS, ROOT

QUICK = (CONFIGS / "quick.yaml").read_text()
MEMORY = 1 << 30  # address space of a child [bytes]: Python, numpy, scipy and a small mission fit
FILE_SIZE = 20 << 20  # largest file a child may write [bytes]
COMMANDS = ("check", "sim", "run")
SAFETY_TIMEOUT = 300  # [s] only so that a regression cannot hang the suite


def edited(**replace: str) -> str:
    """quick.yaml with whole lines replaced, by key: ``edited(seed="seed: 4")``."""
    lines = QUICK.splitlines()
    for key, text in replace.items():
        idx = next(k for k, line in enumerate(lines) if line.startswith((f"{key}:", f"  {key}:")))
        lines[idx] = text
    return "\n".join(lines) + "\n"


GRID = "  # initial: the default grid"


def argv(command: str, mission: Path, out: Path) -> list[str]:
    return [command, str(mission)] if command == "check" else [command, str(mission), "--out", str(out), "--no-progress"]


def _limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_SIZE, FILE_SIZE))


def run_limited(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    code = "import sys; from runtime.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, *args], cwd=cwd, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, preexec_fn=_limits,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=SAFETY_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the child and its process group
        proc.communicate()
        pytest.fail(f"fleet {' '.join(args[:1])} did not answer within the suite's safety timeout")
    finally:
        _kill_started_in(cwd)
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def _kill_started_in(where: Path) -> None:
    """Kill, by PID, any process left behind whose command line names this test's directory
    (robot agents of a fleet run started by a regression live in their own process groups)."""
    mark = (str(where).rstrip("/") + "/").encode()  # test_x1/ is not a prefix of test_x10/
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if mark in (entry / "cmdline").read_bytes():
                os.kill(int(entry.name), signal.SIGKILL)
        except (OSError, ValueError):
            pass


def assert_one_line(code: int, err: str, field: str, out_dir: Path) -> str:
    assert code == 2, err[-2000:]
    lines = err.strip().splitlines()
    assert len(lines) == 1, err[-2000:]
    assert lines[0].split("error: ", 1)[1].startswith(field), lines[0]
    assert "Traceback" not in err
    assert len(lines[0]) < 400
    assert not out_dir.exists()  # nothing was started or written
    return lines[0]


def bomb(levels: int = 9) -> str:
    """Billion laughs in flow style: the last list stands for 9**levels strings."""
    items = ["&l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    items += [f"&l{k} [" + ", ".join([f"*l{k - 1}"] * 9) + "]" for k in range(1, levels)]
    return "[" + ", ".join(items) + "]"


# -- the alias bomb ------------------------------------------------------------------------

@pytest.mark.parametrize("field", ["seed", "name"])
@pytest.mark.parametrize("command", COMMANDS)
def test_alias_bomb_in_a_scalar_field_is_refused_in_bounded_memory(tmp_path: Path, command: str, field: str) -> None:
    mission = tmp_path / "bomb.yaml"
    mission.write_text(edited(**{field: f"{field}: {bomb()}"}))
    res = run_limited(argv(command, mission, tmp_path / "out"), tmp_path)
    line = assert_one_line(res.returncode, res.stderr, field, tmp_path / "out")
    assert "aliases" in line


def test_the_loader_refuses_an_alias_bomb_after_a_bounded_number_of_values() -> None:
    """The composer counts each alias where it is used and stops at MAX_NODES."""
    counted: list[int] = []

    class Counting(missionfile.MissionLoader):  # type: ignore[misc,valid-type]
        def _account(self, node):  # type: ignore[no-untyped-def]
            super()._account(node)
            counted.append(self._sizes[id(node)])

    loader = Counting(f"seed: {bomb()}\n")
    with pytest.raises(MissionError) as err:
        loader.get_single_data()
    assert err.value.path.startswith("seed[")
    # Only the value that crossed the bound was counted beyond it: 9 ** 9 was never built.
    assert max(counted) <= missionfile.MAX_NODES
    assert len(counted) < 200


@pytest.mark.parametrize("libyaml", [True, False])
def test_both_loaders_bound_aliases_and_read_yaml12_floats(libyaml: bool) -> None:
    if libyaml and not yaml.__with_libyaml__:
        pytest.skip("PyYAML without libyaml")
    cls = missionfile.loader_class(libyaml)
    loader = cls("a: 1e9\nb: &b [1, 2]\nc: *b\nd: {<<: {x: 1}, y: 2}\n")
    assert loader.get_single_data() == {"a": 1e9, "b": [1, 2], "c": [1, 2], "d": {"x": 1, "y": 2}}
    with pytest.raises(MissionError, match="aliases"):
        cls(f"seed: {bomb()}\n").get_single_data()


def test_anchors_and_merge_keys_of_real_missions_still_load(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = edited(topology="topology:\n  - &first {at: 0, preset: ring}\n  - &later {at: 5, preset: reverse_ring}\n"
                           "  - {<<: *later, at: 10}\n  - {<<: *first, at: 12}")
    text = text.replace("  - {at: 0, preset: ring}\n", "")
    mission = tmp_path / "anchors.yaml"
    mission.write_text(text)
    assert main(["check", str(mission)]) == 0, capsys.readouterr().err
    raw = missionfile.read_yaml(mission)
    assert [(g["at"], g["preset"]) for g in raw["topology"]] == [(0, "ring"), (5, "reverse_ring"),
                                                                 (10, "reverse_ring"), (12, "ring")]


def test_error_messages_render_a_bounded_part_of_a_value() -> None:
    calls = 0

    class Item:
        def __repr__(self) -> str:
            nonlocal calls
            calls += 1
            return "item"

    huge = [Item() for _ in range(100_000)]
    text = schema.show(huge)
    assert len(text) <= 60
    assert calls <= 10  # not one repr per item
    assert len(schema.show({"a": [[[[[1]]]]]} )) <= 60
    assert schema.show(10 ** 5000) == "<int>"  # Python refuses to print it; show() does not raise


# -- robots.count -------------------------------------------------------------------------

@pytest.mark.parametrize("command", COMMANDS)
def test_robot_count_beyond_what_the_runtime_can_hold(tmp_path: Path, command: str) -> None:
    mission = tmp_path / "big.yaml"
    mission.write_text(edited(count="  count: 100000", initial=GRID))  # grid default
    res = run_limited(argv(command, mission, tmp_path / "out"), tmp_path)
    line = assert_one_line(res.returncode, res.stderr, "robots.count", tmp_path / "out")
    assert "<= 1000" in line


@pytest.mark.parametrize("only", [None, ",".join(str(i) for i in range(201))])
def test_fleet_run_starts_at_most_200_robot_processes_on_one_host(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, only: str | None) -> None:
    started: list[object] = []

    def no_process(*a: object, **k: object) -> None:
        started.append(a)
        raise RuntimeError("the test refuses to start a process")

    monkeypatch.setattr(subprocess, "Popen", no_process)
    mission = tmp_path / "m.yaml"
    mission.write_text(edited(count="  count: 250", initial=GRID, duration="duration: 3") +
                       "record: {estimates: none}\n")
    args = ["run", str(mission), "--out", str(tmp_path / "out"), "--no-progress"] + (["--only", only] if only else [])
    line = assert_one_line(main(args), capsys.readouterr().err, "robots.count", tmp_path / "out")
    assert f"would start {250 if only is None else 201} robot processes on this host" in line
    assert started == []


def test_largest_robot_count_loads() -> None:
    raw = yaml.safe_load(QUICK)
    raw["robots"] = {"count": 1000, "dims": 3}
    raw["centroid"]["path"] = {"kind": "line", "from": [0.5, 0.5, 0.0], "to": [1.5, 0.5, 0.0]}
    raw["record"] = {"estimates": "own"}
    from robots import mission as mission_mod

    m = mission_mod.parse(raw)
    assert m.n_robots == mission_mod.MAX_ROBOTS == 1000


# -- run size ---------------------------------------------------------------------------

@pytest.mark.parametrize("command", COMMANDS)
def test_tiny_sample_time_is_refused_before_anything_runs(tmp_path: Path, command: str) -> None:
    mission = tmp_path / "tiny.yaml"
    mission.write_text(edited(sample_time="sample_time: 1e-9"))
    res = run_limited(argv(command, mission, tmp_path / "out"), tmp_path)
    line = assert_one_line(res.returncode, res.stderr, "sample_time", tmp_path / "out")
    assert "1.5e+10 ticks" in line
    assert "allow_large" in line


@pytest.mark.parametrize("command", COMMANDS)
def test_recording_too_large_names_record_estimates(tmp_path: Path, command: str) -> None:
    # 1000 robots recording their full estimates (2000 values each) for 434 ticks: ~18 GB.
    mission = tmp_path / "all.yaml"
    mission.write_text(edited(count="  count: 1000", initial=GRID, duration="duration: 130"))
    res = run_limited(argv(command, mission, tmp_path / "out"), tmp_path)
    line = assert_one_line(res.returncode, res.stderr, "record.estimates", tmp_path / "out")
    assert "GB" in line


def test_allow_large_lets_a_large_run_through_and_check_warns(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "long.yaml"
    mission.write_text(edited(sample_time="sample_time: 1e-4", duration="duration: 150\nallow_large: true"))
    assert main(["check", str(mission)]) == 0
    out = capsys.readouterr().out
    assert "run size: 1500001 ticks x 4 robots" in out
    assert "warning: allow_large" in out
    assert main(["check", "--strict", str(mission)]) == 1
    mission.write_text(edited(sample_time="sample_time: 1e-4", duration="duration: 150"))
    assert main(["check", str(mission)]) == 2
    assert "sample_time: " in capsys.readouterr().err


def test_check_of_a_long_saturated_mission_samples_a_bounded_grid(tmp_path: Path) -> None:
    # 200001 ticks of 100 s: the input bound used to sample the reference every 0.1 s (2e8 times, 1.6 GB).
    mission = tmp_path / "long.yaml"
    mission.write_text(edited(sample_time="sample_time: 100", duration="duration: 2.0e7",
                              control="control: {law: saturated}"))
    res = run_limited(["check", str(mission)], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "over the mission (sampled every 200 s)" in res.stdout


def test_check_reports_the_run_size(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(CONFIGS / "experiment1.yaml")]) == 0
    assert "run size: 567 ticks x 5 robots, recording about 3.4 MB" in capsys.readouterr().out


# -- YAML 1.2 floats ---------------------------------------------------------------------

@pytest.mark.parametrize("text", ["1e9", "1.0e9", "1E9", "+1.0e9", "1.0e+9", "1_000.0e6"])
def test_floats_with_an_unsigned_exponent_are_numbers(text: str) -> None:
    assert missionfile.parse_yaml(f"v: {text}\n", "t")["v"] == 1e9


def test_yaml12_floats_other_forms() -> None:
    raw = missionfile.parse_yaml("a: -2E-3\nb: .5e1\nc: 2e0\nd: 1e\ne: e9\nf: 0x1e\ng: '1e9'\n", "t")
    assert raw == {"a": -2e-3, "b": 5.0, "c": 2.0, "d": "1e", "e": "e9", "f": 30, "g": "1e9"}


@pytest.mark.parametrize("command", COMMANDS)
def test_duration_in_exponent_form_is_a_number(tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str) -> None:
    # 1.0e9 s is a number now, so the error is the run size, not "expected a finite number, got '1.0e9'".
    mission = tmp_path / "e9.yaml"
    mission.write_text(edited(duration="duration: 1.0e9"))
    code = main(argv(command, mission, tmp_path / "out"))
    line = assert_one_line(code, capsys.readouterr().err, "duration", tmp_path / "out")
    assert "3.33e+09 ticks" in line
    mission.write_text(edited(duration="duration: 1.5e1"))
    assert main(["check", str(mission)]) == 0
    assert "duration 15 s (51 ticks)" in capsys.readouterr().out


# -- names that become paths and keys ----------------------------------------------------

@pytest.mark.parametrize(("edit", "field"), [
    ({"name": "name: ../../x\nfleet: ok"}, "name"),
    ({"name": "name: ok\nfleet: ../x"}, "fleet"),
    ({"name": "name: sub/../../../x\nfleet: ok"}, "name"),
    ({"name": "name: .hidden\nfleet: ok"}, "name"),
    ({"name": "name: a b"}, "name"),
    ({"name": "name: " + "x" * 65}, "name"),
    ({"name": "name: ok\nfleet: a*"}, "fleet"),
])
@pytest.mark.parametrize("command", COMMANDS)
def test_names_outside_the_safe_pattern(tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str,
                                        edit: dict[str, str], field: str) -> None:
    mission = tmp_path / "name.yaml"
    mission.write_text(edited(**edit))
    runs = tmp_path / "cwd"
    runs.mkdir()
    cwd = os.getcwd()
    os.chdir(runs)  # the default run directory is runs/<name>-<time>, relative to here
    try:
        code = main([command, str(mission)] + ([] if command == "check" else ["--no-progress"]))
    finally:
        os.chdir(cwd)
    assert_one_line(code, capsys.readouterr().err, field, tmp_path / "out")
    assert list(tmp_path.rglob("*-2*")) == []  # no run directory anywhere


# -- duplicates ----------------------------------------------------------------------------

@pytest.mark.parametrize("command", COMMANDS)
def test_duplicate_edge_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str) -> None:
    mission = tmp_path / "dup.yaml"
    mission.write_text(edited(topology="topology:\n  - {at: 0, edges: [[0, 1], [1, 2], [2, 3], [3, 0], [0, 1]]}")
                       .replace("  - {at: 0, preset: ring}\n", ""))
    code = main(argv(command, mission, tmp_path / "out"))
    line = assert_one_line(code, capsys.readouterr().err, "topology[0].edges[4]", tmp_path / "out")
    assert "[0, 1] is given twice (first as topology[0].edges[0])" in line


def test_duplicate_key_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "dupkey.yaml"
    mission.write_text(QUICK + "seed: 4\n")
    assert_one_line(main(["check", str(mission)]), capsys.readouterr().err, "seed", tmp_path / "out")
    mission.write_text(QUICK.replace("gains: {observer: 0.6,", "gains: {observer: 0.7, observer: 0.6,"))
    line = assert_one_line(main(["check", str(mission)]), capsys.readouterr().err, "gains.observer", tmp_path / "out")
    assert "given twice" in line


# -- other holes -------------------------------------------------------------------------

@pytest.mark.parametrize(("edit", "field", "says"), [
    ({"seed": "seed: " + "[" * 40 + "]" * 40}, "seed", "nested deeper than 32"),
    ({"seed": "seed: " + "{a: " * 40 + "1" + "}" * 40}, "seed.a.a", "nested deeper than 32"),
    ({"seed": "seed: &r [*r]"}, "seed[0]", "refers to a value that contains it"),
    ({"seed": "seed: " + "9" * 5000}, "seed", "a number of 5000 characters"),
    ({"seed": "seed: .nan"}, "seed", "expected an integer"),
    ({"sample_time": "sample_time: .inf"}, "sample_time", "expected a finite number"),
    ({"sample_time": "sample_time: -0.3"}, "sample_time", "expected a number > 0"),
    ({"sample_time": "sample_time: 1e-300", "duration": "duration: 1e300"}, "sample_time", "ticks"),
    ({"seed": "seed: 3\n1: 2"}, "1", "unknown field"),
    ({"seed": "seed: 3\nfaults: [{at: -1, kind: kill, robot: 1}]"}, "faults[0].at", "expected a number >= 0"),
    ({"seed": "seed: [" + ", ".join(["0"] * 300_000) + "]"}, "seed", "more than 250000 values"),
    ({"name": "name: quick\napp: 'os:getcwd'"}, "app", "'os:getcwd' is not an application"),
    ({"name": "name: !!binary aGVsbG8="}, "name", "expected a name"),
])
def test_other_bad_documents(tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: dict[str, str],
                             field: str, says: str) -> None:
    mission = tmp_path / "m.yaml"
    mission.write_text(edited(**edit))
    line = assert_one_line(main(["check", str(mission)]), capsys.readouterr().err, field, tmp_path / "out")
    assert says in line


@pytest.mark.parametrize(("key", "item", "field"), [
    ("faults", "{at: 1, kind: stall, robot: 1, duration: 0.1}", "faults"),
    ("partitions", "{window: [1, 2], groups: [[0, 1], [2, 3]]}", "network.partitions"),
])
def test_fault_schedules_are_bounded(tmp_path: Path, capsys: pytest.CaptureFixture[str], key: str, item: str,
                                     field: str) -> None:
    # fleet check compares every interval with every fault: 2000 stalls took 18 s, 20000 would take half an hour.
    body = ", ".join([item] * 1001)
    text = QUICK + (f"faults: [{body}]\n" if key == "faults" else f"network: {{partitions: [{body}]}}\n")
    mission = tmp_path / "faults.yaml"
    mission.write_text(text)
    line = assert_one_line(main(["check", str(mission)]), capsys.readouterr().err, field, tmp_path / "out")
    assert "at most 1000 items, got 1001" in line


def test_invalid_yaml_says_where_and_what(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "deep.yaml"
    mission.write_text(edited(seed="seed: " + "[" * 5000 + "]" * 5000))  # libyaml stops at 1000 levels
    assert main(["check", str(mission)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "not valid YAML at line 4, column" in err
    mission.write_text(edited(seed="seed: !!python/object:" + "x" * 5000 + " 1"))
    assert main(["check", str(mission)]) == 2
    err = capsys.readouterr().err
    assert "could not determine a constructor" in err
    assert len(err) < 400


def test_topology_cycle_with_too_many_switches(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "cycle.yaml"
    mission.write_text(QUICK.replace("topology:\n  - {at: 0, preset: ring}\n",
                                     "topology: {cycle: [{preset: ring}, {preset: reverse_ring}], every: 1e-6}\n"))
    line = assert_one_line(main(["check", str(mission)]), capsys.readouterr().err, "topology.every", tmp_path / "out")
    assert "1.5e+07 graphs" in line


def test_a_cycle_holds_each_preset_once_and_bounds_explicit_edges() -> None:
    from runtime.fields import parse_schedule
    from runtime.topology import MAX_EDGES

    s = parse_schedule({"cycle": [{"preset": "complete"}, {"preset": "ring"}], "every": 1.0}, "topology", 300, 130.0)
    assert len(s.graphs) == 131
    assert len({id(g) for g in s.graphs}) == 2  # 65 complete graphs on 300 robots share one object
    edges = [[j, i] for j in range(300) for i in range(300) if i != j]  # 89700 edges, repeated 66 times
    with pytest.raises(MissionError, match=f"more than {MAX_EDGES} edges"):
        parse_schedule({"cycle": [{"edges": edges}, {"preset": "ring"}], "every": 1.0}, "topology", 300, 130.0)


def test_check_analyses_each_distinct_graph_once(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from robots import analysis

    calls: list[int] = []
    real = analysis.analyse_schedule
    monkeypatch.setattr(analysis, "analyse_schedule", lambda graphs, *a, **k: calls.append(len(graphs)) or real(graphs, *a, **k))
    mission = tmp_path / "cycle.yaml"
    mission.write_text(QUICK.replace("topology:\n  - {at: 0, preset: ring}\n",
                                     "topology: {cycle: [{preset: ring}, {preset: reverse_ring}], every: 0.01}\n"))
    assert main(["check", str(mission)]) == 0
    out = capsys.readouterr().out
    assert calls == [2]  # not 1501
    # Identical intervals on one line each (the empty one at 15 s left out).
    assert "topology[0, 2, 4, ..., 1498] ring [0, 0.01), [0.02, 0.03), [0.04, 0.05), ..., " \
        "[14.98, 14.99) s (750 intervals): strongly connected" in out
    assert "topology[1, 3, 5, ..., 1499] reverse_ring [0.01, 0.02), [0.03, 0.04), [0.05, 0.06), ..., " \
        "[14.99, 15) s (750 intervals): strongly connected" in out


def test_oversized_file_is_refused_before_parsing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "huge.yaml"
    mission.write_text(QUICK + "# " + "x" * missionfile.MAX_BYTES + "\n")
    code = main(["check", str(mission)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "more than 1048576 bytes" in err


def test_non_utf8_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tmp_path / "latin.yaml"
    mission.write_bytes(QUICK.encode() + b"# caf\xe9\n")
    assert main(["check", str(mission)]) == 2
    assert "not UTF-8" in capsys.readouterr().err


# -- the bundled missions ------------------------------------------------------------------

@pytest.mark.parametrize("path", sorted(p.relative_to(CONFIGS).as_posix()
                                        for p in [*CONFIGS.glob("*.yaml"), *CONFIGS.glob("soak/*.yaml")]))
def test_bundled_missions_check(path: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(CONFIGS / path)]) == 0, capsys.readouterr().err
    assert capsys.readouterr().out.strip().splitlines()[-1].endswith(("ok", "warnings)"))


@pytest.mark.parametrize("path", sorted(p.name for p in CONFIGS.glob("campaigns/*.yaml")))
def test_bundled_campaigns_generate_valid_missions(path: str) -> None:
    from runtime import campaign

    assert campaign.prepare(campaign.load_campaign(CONFIGS / "campaigns" / path))


@pytest.mark.parametrize("argv_", [["agent", "--fleet", "../x", "--id", "0"],
                                   ["router", "--fleet", "a/*", "--robots", "3"]])
def test_fleet_id_on_the_command_line_is_a_safe_name(argv_: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    # The id becomes a Zenoh key chunk (fleet/<id>/...); refused before any session opens.
    assert main(argv_) == 2
    assert "argument --fleet: expected a name of letters" in capsys.readouterr().err.strip().splitlines()[-1]
