"""Hostile input files: every field of the scenario, sweep and hardware schemas set to NaN, infinities,
negative, zero, huge and wrongly typed values, and files hostile as a whole (duplicate keys, alias
bombs, deep nesting, non-UTF-8 bytes, huge files, names that climb out of runs/).

A value the field's type or stated bound (`wallbounce.model.bounds`) refuses must be refused through
the command line with exit status 2 and one `FILE: KEY: REASON` line naming that field; a value both
allow must load as written, or be refused (as cleanly) by one of the documented rules that link
fields (CROSS_FIELD_KEYS). Nothing is simulated: the command line's simulation, sweep and hardware
loop are replaced by a function that fails the test.
"""

import dataclasses
import os
import subprocess
import sys
import types
import typing

import pytest
import yaml
from sweep_helpers import BASE

from wallbounce import cli
from wallbounce.hardware.config import HardwareConfig, load_hardware_config
from wallbounce.model.bounds import NO_BOUND, field_bound
from wallbounce.sim.scenario import DIAGRAMS_DIR, Scenario, load_scenario
from wallbounce.sim.schema import MAX_FILE_BYTES
from wallbounce.sweep import load_sweep
from wallbounce.sweep.executors import PACKAGE_ROOT
from wallbounce.sweep.spec import SweepSpec

NAN, INF = float("nan"), float("inf")
HOSTILE = {
    float: [NAN, INF, -INF, -1.0, 0.0, 1e300, "text", [1.0], True],
    int: [-1, 0, 10**12, 1.5, "text", True],
    bool: [1, "text"],
    str: ["../..", "", 7, "x" * 100],
    "numbers": [[NAN], [], [1.0], [1.0, 1.0], [1.0, 1.0, 1.0], [-1.0, -1.0], 5.0, ["a"]],
    "bools": [[1], True],
}
# Rules that link fields, or that no one field states (each checked in tests/test_scenario.py).
CROSS_FIELD_KEYS = ("initial.position", "initial.lean_deg", "walls/obstacles", "walls[0].end", "surfaces[0].size",
                    "surfaces[0].mesh", "world_file",
                    "contact.min_normal_force", "schedule.start_threshold", "arm_controller.release_gap", "plant",
                    "overrides.latency", "vary.")
# Values that load as something else, as documented: a wall or obstacle without a name is named by its index.
LOADS_AS = {(("walls", 0, "name"), ""): "wall_0", (("obstacles", 0, "name"), ""): "obstacle_0",
            (("surfaces", 0, "name"), ""): "surface_0"}
# Items of lists of records start from one that is valid and far from the robot.
LIST_ITEMS = {"walls": {"start": [5.0, -1.0], "end": [5.0, 1.0]}, "obstacles": {"center": [5.0, 5.0]},
              "surfaces": {"position": [5.0, 5.0, 1.0]}, "pushes": {}}


def _fields(schema) -> list[tuple[str, typing.Any, object]]:
    if dataclasses.is_dataclass(schema):
        hints = typing.get_type_hints(schema)
        return [(f.name, hints[f.name], field_bound(f)) for f in dataclasses.fields(schema)]
    return [(f.name, f.type, NO_BOUND) for f in schema.__fields__]  # a Drake struct


def _unwrap(kind):
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        return next(arg for arg in typing.get_args(kind) if arg is not type(None))
    return kind


def leaves(schema, path=(), members=None):
    """(key path, type, bound) of every scalar or list-of-scalars field below `schema`."""
    for name, kind, bound in _fields(schema):
        bound = members.get(name, bound) if members else bound
        kind = _unwrap(kind)
        item = typing.get_args(kind)[0] if typing.get_origin(kind) is list else None
        if dataclasses.is_dataclass(kind) or hasattr(kind, "__fields__"):
            yield from leaves(kind, (*path, name), bound.members)
        elif item is not None and (dataclasses.is_dataclass(_unwrap(item))):
            yield from leaves(_unwrap(item), (*path, name, 0))
        else:
            yield (*path, name), kind, bound


def key_of(path) -> str:
    return "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if i else p) for i, p in enumerate(path))


def document(path, value, base: dict) -> dict:
    """`base` with the field at `path` set to `value` (a list of records gets one valid item)."""
    doc = yaml.safe_load(yaml.safe_dump(base))
    node = doc
    for here, after in zip(path, path[1:]):
        if isinstance(after, int):
            node[here] = [dict(LIST_ITEMS.get(here, {}))]
            node = node[here][0]
        elif not isinstance(here, int):
            node = node.setdefault(here, {})
    node[path[-1]] = value
    return doc


def refused_by_field(kind, bound, value) -> bool:
    """Whether the field's type or stated bound refuses `value` (the module doc's first case)."""
    if typing.get_origin(kind) is list:
        item = typing.get_args(kind)[0]
        if not isinstance(value, list) or any(refused_by_field(item, NO_BOUND, v) for v in value):
            return True
        return bound.length_problem(value) is not None or any(
            isinstance(v, (int, float)) and bound.number_problem(v) is not None for v in value)
    if kind is bool:
        return not isinstance(value, bool)
    if kind is str:
        return not isinstance(value, str) or bound.string_problem(value) is not None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and isinstance(value, float)):
        return True
    return bound.number_problem(value) is not None


def hostile_values(kind):
    if typing.get_origin(kind) is list:
        return HOSTILE["bools" if typing.get_args(kind)[0] is bool else "numbers"]
    return HOSTILE.get(kind, [])


SWEEP_BASE = {"scenario": str(BASE), "overrides": {"controller": "balance"}}
HARDWARE_BASE = {"scenario": str(DIAGRAMS_DIR / "disturbance_rejection.yaml")}
KINDS = {  # file kind: (schema, base document, command line, loader)
    "scenario": (Scenario, {}, lambda p: ["run", str(p)], load_scenario),
    "sweep": (SweepSpec, SWEEP_BASE, lambda p: ["sweep", str(p), "--output", str(p) + ".out"], load_sweep),
    "hardware": (HardwareConfig, HARDWARE_BASE, lambda p: ["hardware", str(p)], load_hardware_config),
}


def cases():
    for kind, (schema, base, _, _) in KINDS.items():
        for path, field_type, bound in leaves(schema):
            if path[-1] == "description":
                continue  # free text
            for value in hostile_values(field_type):
                yield kind, path, value, refused_by_field(field_type, bound, value)


CASES = list(cases())


@pytest.fixture
def nothing_runs(monkeypatch):
    def accepted(*args, **kwargs):
        raise AssertionError("a hostile file was accepted and would have run")

    import wallbounce.hardware.loop
    import wallbounce.sim.simulation
    import wallbounce.sweep

    monkeypatch.setattr(wallbounce.sim.simulation, "run_scenario", accepted)
    monkeypatch.setattr(wallbounce.sweep, "run_sweep", accepted)
    monkeypatch.setattr(wallbounce.hardware.loop, "MessageDrivenLoop", accepted)


def refusal(capsys, argv) -> str:
    """The one error line of a refused command line (exit status 2)."""
    try:
        status = cli.main(argv)
    except SystemExit as exit_:
        status = exit_.code
    err = capsys.readouterr().err
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_the_generator_covers_every_field():
    keys = {(kind, key_of(path)) for kind, path, _, _ in CASES}
    for expected in [("scenario", "hybrid_mpc.sqp.iterations"), ("scenario", "plant.time_step"),
                     ("scenario", "walls[0].thickness"), ("scenario", "initial.yaw_rate_deg"),
                     ("scenario", "schedule.min_duration"), ("scenario", "latency.hybrid"),
                     ("sweep", "vary.push_magnitude.uniform"), ("sweep", "trials"),
                     ("hardware", "limits.max_torque_rate"), ("hardware", "lcm.url")]:
        assert expected in keys
    assert sum(refused for *_, refused in CASES) > 500 and sum(not refused for *_, refused in CASES) > 100


@pytest.mark.parametrize("kind", KINDS)
def test_every_hostile_field_value_is_refused_by_key_or_loads_as_written(tmp_path, capsys, nothing_runs, kind):
    schema, base, command, load = KINDS[kind]
    for number, (case_kind, path, value, refused) in enumerate(CASES):
        if case_kind != kind:
            continue
        key = key_of(path)
        file = tmp_path / f"{kind}_{number}.yaml"
        file.write_text(yaml.safe_dump(document(path, value, base)))
        context = f"{key} = {value!r}"
        if refused:
            line = refusal(capsys, command(file))
            assert line.startswith(f"error: {file}: {key}"), f"{context}: {line}"
            continue
        try:
            loaded = load(file)
        except ValueError as error:  # a rule linking fields: as clean, by its own key
            assert str(error).startswith(f"{file}: ") and str(error).split(": ")[1].startswith(
                CROSS_FIELD_KEYS), f"{context}: {error}"
            continue
        target = loaded[0] if kind == "hardware" else (loaded.spec if kind == "sweep" else loaded)
        for part in path:
            target = target[part] if isinstance(part, int) else getattr(target, part)
        expected = LOADS_AS.get((path, value), value) if isinstance(value, str) else value
        assert target == expected, context


WHOLE_FILES = [  # (id, file bytes, key, a piece of the reason)
    ("duplicate_key", b"duration: 1.0\nduration: 2.0\n", "duration", "twice"),
    ("duplicate_nested_key", b"initial: {yaw_deg: 1, yaw_deg: 2}\n", "initial.yaw_deg", "twice"),
    ("alias_bomb", b"a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + b"".join(
        b"%s: &%s [%s]\n" % (bytes([c]), bytes([c]), b", ".join([b"*" + bytes([c - 1])] * 10))
        for c in range(ord("b"), ord("h"))), "e[7]", "YAML nodes"),  # where the expansion passes 100,000
    ("deep_nesting", b"[" * 100_000 + b"]" * 100_000, "", "nests deeper"),
    ("not_utf8", b"name: caf\xe9\n", "", "not UTF-8"),
    ("huge", b"#" * (MAX_FILE_BYTES + 1), "", "larger than"),
    ("name_climbs_out", b"name: ../../etc\n", "name", "must match"),
    ("name_absolute", b"name: /tmp/x\n", "name", "must match"),
    ("lean_as_a_whole", b"initial: {lean_deg: [19.9, 19.9]}\n", "initial.lean_deg", "27.9 degrees"),
    ("coarse_time_step", b"plant: {time_step: 0.5}\n", "plant.time_step", "at most 10 ms"),
    ("endless", b"duration: 1e300\n", "duration", "resource limit"),
    ("too_many_knots", b"hybrid_mpc: {num_intervals: 100000000}\n", "hybrid_mpc.num_intervals", "resource"),
    ("zero_weight", b"contact_implicit_mpc: {weights: {momentum: 0}}\n", "contact_implicit_mpc.weights.momentum",
     "positive"),
]


@pytest.mark.parametrize("case, data, key, reason", WHOLE_FILES, ids=[c[0] for c in WHOLE_FILES])
def test_hostile_scenario_files_are_refused_before_they_are_built(tmp_path, capsys, nothing_runs,
                                                                  case, data, key, reason):
    file = tmp_path / f"{case}.yaml"
    file.write_bytes(data)
    line = refusal(capsys, ["run", str(file)])
    assert line.startswith(f"error: {file}: {key or '<top level>'}: ") and reason in line, line
    assert len(line) < 300  # never the file's content


def test_a_system_file_as_base_scenario_is_refused_without_its_content(tmp_path, capsys, nothing_runs):
    secret = tmp_path / "secret.yaml"
    secret.write_text("root:x:0:0:root:/root:/bin/bash\n" + "daemon:x:1:1:daemon:/usr/sbin:/bin/sh\n" * 50)
    for scenario in ("/etc/passwd", str(secret)):
        file = tmp_path / "sweep.yaml"
        file.write_text(yaml.safe_dump({"scenario": scenario}))
        line = refusal(capsys, ["sweep", str(file), "--output", str(tmp_path / "out")])
        assert "daemon" not in line and "/bin/sh" not in line and len(line) < 300, line


@pytest.mark.parametrize("text, key", [("duration: .nan\n", "duration"),
                                       ("a: 1\na: 2\n", "a"),
                                       ("initial: {yaw_rate_deg: .nan}\n", "initial.yaw_rate_deg")])
def test_the_installed_command_refuses_with_status_2(tmp_path, text, key):
    file = tmp_path / "bad.yaml"
    file.write_text(text)
    result = subprocess.run([sys.executable, "-m", "wallbounce.cli", "run", str(file)], capture_output=True,
                            text=True, timeout=300, env={**os.environ, "PYTHONPATH": PACKAGE_ROOT})
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [result.stderr.strip()]
    assert result.stderr.startswith(f"error: {file}: {key}: ") and "Traceback" not in result.stderr
