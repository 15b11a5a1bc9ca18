"""Bad inputs (issue 13): every entry point refuses them with exit status 2 / ``ValueError`` naming the
parameter, no traceback, nothing written, before any compile of the work.

Every scenario leaf, config field, spec distribution key and schedule key and every number option of the
command line is parametrised (pure Python: microseconds each); ``hypothesis`` (derandomised, no example
database) draws a few values within each, besides one explicit example of every kind of malformed value.
The CLI runs in this process (``tests.test_cli_io.cli_in_process``); every refusal through it, and each
command's last refusal before its work on a configuration no other test compiles, records the programs
JAX compiles (``jax.monitoring``) and finds only the validation's own (:data:`VALIDATION_PROGRAMS`).
The fixed list at the end holds the issue's own examples.
"""

import contextlib
import dataclasses
import json
import math
import re
import tempfile
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import quadswitch_jax as qs
from quadswitch_jax import tune
from quadswitch_jax.sim import scenario_files
from quadswitch_jax import sweep as sw
from quadswitch_jax.sim.params import PARAMETER_GROUPS, SimConfig
from tests.test_cli_io import cli_in_process

FEW = settings(max_examples=3, deadline=None, derandomize=True, database=None,
               suppress_health_check=[HealthCheck.too_slow])
"""A few drawn values per parametrised case (every case runs, and every kind of bad value is an explicit example)."""
SHORT = qs.paper_config(t_final=0.05, metrics_start=0.0)
PAPER = qs.paper_scenario()
LEAVES = [(g, f.name) for g in PARAMETER_GROUPS for f in dataclasses.fields(getattr(PAPER, g))]
LEAF_IDS = [f"{g}.{f}" for g, f in LEAVES]


def naming(name: str) -> str:
    """A regex for ``name`` (e.g. ``gains.eps``) as a whole word: not inside ``gains.eps_bar`` or ``x.gains.eps``."""
    return rf"(?<![\w.]){re.escape(name)}(?![\w])"


# ---------------------------------------------------------------- what a refusal may compile

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"  # jax._src.dispatch.BACKEND_COMPILE_EVENT
VALIDATION_PROGRAMS = frozenset({
    "lyapunov_bounds",  # (9e), (9f): sim/validation.py's one jitted check
    "adt_threshold",  # vartheta* of (10), one program: a spec's require_adt and dwell_factor
    "_sample_variants", "_threefry_seed",  # drawing a sweep's or the tuner's variants to check each one
    "stage", "convert_element_type", "broadcast_in_dim",  # single eager operations (building the paper scenario)
})
"""The programs a refusal may compile (measured: every refusal in this file compiles at most these, from a
fresh process); a rollout, a sweep block, a loss, a Jacobian or any other program is work done before the
input was checked."""


@contextlib.contextmanager
def compiled_programs():
    """The names of the programs JAX compiles (or loads from the persistent cache) inside the block."""
    names = []

    def listen(event, duration, **kwargs):
        if event == COMPILE_EVENT:
            names.append(re.sub(r"^jit\((.*)\)$", r"\1", str(kwargs.get("fun_name"))))

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield names
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def assert_no_work_compiled(names):
    work = sorted(set(names) - VALIDATION_PROGRAMS)
    assert not work, f"compiled before the input was refused: {work}"


def test_the_compile_recorder_sees_a_new_program_and_not_a_cached_one():
    """The check below would pass vacuously if the event were renamed: a fresh jitted function is seen by name."""
    f = jax.jit(lambda x: x + 1.0)
    with compiled_programs() as names:
        f(1.0)
    assert names == ["<lambda>"]
    with compiled_programs() as names:
        f(2.0)
    assert names == []


def refused(*args, match, files=None):
    """Run the CLI in-process in a fresh directory: exit 2, the message matches, no traceback, no --out,
    nothing compiled but the validation's own programs."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name, content in (files or {}).items():
            path = tmp / name
            if content is None:
                path.mkdir()
            elif isinstance(content, bytes):
                path.write_bytes(content)
            else:
                path.write_text(content if isinstance(content, str) else json.dumps(content))
        argv = [a.replace("{tmp}", str(tmp)) for a in args]
        if argv[0] == "sweep" and not any(a == "--n" or a.startswith("--n=") for a in argv):
            argv += ["--n", "4"]
        if "--out" not in argv:
            argv += ["--out", str(tmp / "out")]
        with compiled_programs() as compiled:
            code, stderr = cli_in_process(*argv)
        assert code == 2, (argv, stderr)
        assert "Traceback" not in stderr, stderr
        error = [line for line in stderr.splitlines() if f"quadswitch {argv[0]}: error: " in line]
        assert len(error) == 1, stderr  # one line (argparse's usage before it names every option: not the error)
        assert re.search(match, error[0]), (argv, match, error[0])
        assert not (tmp / "out").exists(), "files were written before the input was refused"
        assert_no_work_compiled(compiled)
        return error[0]


# ---------------------------------------------------------------- every leaf, every config field, every spec key

NOT_NUMBERS = st.one_of(
    st.booleans(), st.none(), st.text(max_size=4),
    st.dictionaries(st.text(max_size=3), st.integers(), min_size=1, max_size=2),
    st.lists(st.one_of(st.booleans(), st.text(min_size=1, max_size=3), st.none()), min_size=1, max_size=3),
    st.tuples(st.floats(-5, 5), st.floats(-5, 5)).map(lambda t: [[t[0], t[1]], [t[0]]]),  # ragged
    st.integers(9, 12).map(lambda d: json.loads("[" * d + "0.5" + "]" * d)),  # too deep
)
"""JSON values that are not a number or a rectangular (nested) list of numbers."""
NOT_NUMBER_EXAMPLES = [True, None, "abc", {"a": 1}, [None, "x"], [[0.5, 0.5], [0.5]], json.loads("[" * 10 + "0.5" + "]" * 10)]
"""One of each kind NOT_NUMBERS draws from: a boolean, null, a string, an object, a list of non-numbers,
a ragged list, a list nested deeper than any leaf."""


def _every_kind(test):
    for value in reversed(NOT_NUMBER_EXAMPLES):
        test = example(value=value)(test)
    return test


@pytest.mark.parametrize("leaf", LEAVES, ids=LEAF_IDS)
@FEW
@given(value=NOT_NUMBERS)
@_every_kind
def test_a_leaf_that_is_not_numbers_is_refused_naming_it(leaf, value):
    group, field = leaf
    with pytest.raises(ValueError, match=naming(f"{group}.{field}")):
        scenario_files.apply_overrides(PAPER, SHORT, {group: {field: value}})


READING_OPTION = {"actuator": {"actuation": "rotors"}, "lateral": {"lateral": True}, "sensor": {"sensors": "noisy"}}
"""The option that reads a group: on for its leaves, so validation reaches each leaf's own shape check (with
the option off, any change to the group is refused as ignored, naming the group: ``scenario.actuator sets
['torque_max'] but SimConfig.actuation='ideal' would ignore them``)."""


def _wrong_shapes(group, field):
    """The paper's value of the leaf with a shape one scenario cannot have: a leading (batch) axis, the last
    axis one longer; an empty profile table gets one row of the wrong width. The values are the paper's (or
    ones in an empty table), so only the shape is wrong."""
    base = np.asarray(getattr(getattr(PAPER, group), field))
    if base.size == 0:
        return {"one row too wide": np.ones((1,) + tuple(d + 1 for d in base.shape[1:]) + ((2,) if base.ndim == 1 else ()),
                                           base.dtype)}
    shapes = {"a batch axis": np.stack([base, base])}
    if base.ndim:
        shapes["last axis longer"] = np.concatenate([base, base[..., -1:]], axis=-1)
    return shapes


WRONG_SHAPES = [(g, f, how, value) for g, f in LEAVES for how, value in _wrong_shapes(g, f).items()]


@pytest.mark.parametrize("group, field, how, value", WRONG_SHAPES, ids=[f"{g}.{f}-{h}" for g, f, h, _ in WRONG_SHAPES])
def test_a_leaf_of_the_wrong_shape_is_refused_before_tracing(group, field, how, value):
    config = dataclasses.replace(SHORT, **READING_OPTION.get(group, {}))
    with pytest.raises(ValueError, match=naming(f"{group}.{field}")) as err, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scn, cfg = scenario_files.apply_overrides(PAPER, config, {group: {field: value.tolist()}})
        qs.validate(scn, cfg)
    assert re.search(r"shape|dimension|row", str(err.value)), str(err.value)  # refused for its shape


def _wrong_type(kind):
    text = st.text(min_size=1, max_size=4)
    return {float: st.one_of(st.booleans(), text, st.none(), st.lists(st.floats(0, 1), min_size=1, max_size=2)),
            int: st.one_of(st.booleans(), text, st.floats(0.1, 9.9).filter(lambda x: not x.is_integer()), st.none()),
            bool: st.one_of(st.sampled_from(["false", "true", "no"]), st.integers(0, 1), st.none()),
            str: st.one_of(st.integers(), st.booleans(), st.none(), st.lists(st.text(max_size=3), max_size=2))}[kind]


WRONG_TYPE_EXAMPLES = {float: [True, "1.0", None, [0.5]], int: [True, "2", 2.5, None],
                       bool: ["false", 1, None], str: [3, False, None, ["a"]]}
"""One of each kind _wrong_type draws from, per field type."""
CONFIG_FIELDS = [(f.name, type(f.default)) for f in dataclasses.fields(SimConfig)]


@pytest.mark.parametrize("name, kind", CONFIG_FIELDS, ids=[n for n, _ in CONFIG_FIELDS])
@FEW
@given(data=st.data())
def test_a_config_value_of_the_wrong_type_is_refused_naming_it(name, kind, data):
    for value in WRONG_TYPE_EXAMPLES[kind] + [data.draw(_wrong_type(kind))]:
        with pytest.raises(ValueError, match=rf"config\.{name}\b|SimConfig\.{name}\b"):
            scenario_files.apply_overrides(PAPER, SHORT, {"config": {name: value}})
        with pytest.raises(ValueError, match=rf"SimConfig\.{name}\b"):  # the Python API: the same rule
            qs.validate_config(dataclasses.replace(SHORT, **{name: value}))


DIST_KEYS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "lognormal": ("median", "sigma"),
             "fixed": ("value",), "choice": ("values",)}
DIST_CASES = [(kind, key) for kind in sorted(DIST_KEYS) for key in DIST_KEYS[kind] + ("relative", "shared")]


@pytest.mark.parametrize("kind, key", DIST_CASES, ids=[f"{k}.{key}" for k, key in DIST_CASES])
@FEW
@given(data=st.data())
def test_a_spec_with_a_malformed_distribution_is_refused_naming_it(kind, key, data):
    good = {"uniform": {"low": 0.9, "high": 1.1}, "normal": {"mean": 1.0, "std": 0.01},
            "lognormal": {"median": 1.0, "sigma": 0.1}, "fixed": {"value": 1.0}, "choice": {"values": [0.9, 1.1]}}[kind]
    flags = key in ("relative", "shared")
    examples = ["false", "true", 0, 1, None] if flags else NOT_NUMBER_EXAMPLES
    drawn = data.draw(st.one_of(st.sampled_from(["false", "true", 0, 1, None]), st.text(max_size=3)) if flags else NOT_NUMBERS)
    for bad in examples + [drawn]:
        dist = {"dist": kind, **good, "relative": True, key: bad}
        with pytest.raises(ValueError, match=re.escape("params['vehicle.arm']")):
            sw.spec_from_dict({"params": {"vehicle.arm": dist}})


SCHEDULE_KEYS = {"dwell_time": float, "chatter_bound": float, "mean_extra_gap": float, "max_switches": int,
                 "first_mode": int, "require_adt": bool}


@pytest.mark.parametrize("key", sorted(SCHEDULE_KEYS))
@FEW
@given(data=st.data())
def test_a_spec_schedule_value_of_the_wrong_type_is_refused_naming_it(key, data):
    kind = SCHEDULE_KEYS[key]
    examples = [v for v in WRONG_TYPE_EXAMPLES[kind] if v is not None or key == "require_adt"]
    for bad in examples + [data.draw(_wrong_type(kind).filter(lambda v: v is not None or key == "require_adt"))]:
        with pytest.raises(ValueError, match=rf"schedule\.{key}\b"):
            sw.spec_from_dict({"schedule": {"dwell_time": 10.0, key: bad}})


# ---------------------------------------------------------------- generated files and arguments through the CLI

BAD_FILES = st.one_of(
    st.binary(min_size=1, max_size=16).filter(lambda b: not _is_json_object(b)),
    st.sampled_from(["", "{", "[1, 2", "5", "null", "true", '"text"', "[" * 5000 + "]" * 5000, "[" * 100000]),
)


def _is_json_object(raw: bytes) -> bool:
    try:
        return isinstance(json.loads(raw.decode("utf-8")), dict)
    except (UnicodeDecodeError, ValueError):
        return False


FILE_TARGETS = [("simulate", "--scenario", "scenario"), ("sweep", "--spec", "spec"), ("tune", "--gains", "gains"),
                ("sweep", "--scenario", "scenario")]


@pytest.mark.parametrize("command, flag, what", FILE_TARGETS, ids=[f"{c}{f}" for c, f, _ in FILE_TARGETS])
@settings(FEW, max_examples=5)
@given(content=BAD_FILES)
def test_a_file_that_is_not_a_json_object_is_refused(command, flag, what, content):
    refused(command, flag, "{tmp}/f.json", match=rf"{what}|{flag}", files={"f.json": content})


COMMANDS = ("simulate", "sweep", "tune")
CLI_LEAVES = [(g, f, COMMANDS[i % 3], NOT_NUMBER_EXAMPLES[i % len(NOT_NUMBER_EXAMPLES)]) for i, (g, f) in enumerate(LEAVES)]
"""Every leaf through one of the commands (in turn), with one kind of malformed value (in turn): each command
reads its --scenario file with the same scenario_files.apply_overrides that the test above covers for every leaf and kind."""


@pytest.mark.parametrize("group, field, command, value", CLI_LEAVES, ids=[f"{g}.{f}-{c}" for g, f, c, _ in CLI_LEAVES])
def test_a_scenario_file_with_a_malformed_leaf_is_refused_by_every_command(group, field, command, value):
    refused(command, "--scenario", "{tmp}/s.json", match=naming(f"{group}.{field}"), files={"s.json": {group: {field: value}}})


NUMBER_OPTIONS = [  # (command, option, rule of its values, what the message names)
    ("simulate", "--dt", "positive", r"--dt|SimConfig\.dt"), ("simulate", "--t-final", "positive", r"--t-final|t_final"),
    ("simulate", "--save-every", "positive_int", r"--save-every|save_every"),
    ("simulate", "--control-rate", "positive", r"--control-rate"), ("simulate", "--accel-delay", "nonnegative_int", r"accel.delay"),
    ("sweep", "--n", "positive_int", r"--n\b"), ("sweep", "--seed", "seed", r"--seed"),
    ("sweep", "--memory-budget-gb", "positive", r"--memory-budget-gb"), ("sweep", "--chunk-size", "positive_int", r"--chunk-size"),
    ("sweep", "--transient", "nonnegative", r"--transient|metrics_start"), ("sweep", "--worst", "nonnegative_int", r"--worst"),
    ("sweep", "--divergence-bound", "positive_or_inf", r"--divergence-bound|divergence_bound"),
    ("tune", "--lr", "positive", r"--lr"), ("tune", "--clip", "positive", r"--clip"),
    ("tune", "--cvar-fraction", "fraction", r"--cvar-fraction|cvar_fraction"), ("tune", "--patience", "nonnegative_int", "patience"),
    ("tune", "--eval-every", "positive_int", r"--eval-every|eval_every"), ("tune", "--seed", "seed", r"--seed|seed"),
    ("tune", "--dt", "positive", r"--dt|SimConfig\.dt"), ("tune", "--steps", "nonnegative_int", r"--steps|steps"),
]
NON_NUMBERS = st.sampled_from(["abc", "", "1,5", "0x", "-", "one"])
# not "--": CPython 3.11's argparse reads --flag=-- as the value [] without calling the option's type, and today
# sweep --worst=-- runs the whole sweep and fails at its end with a TypeError (a package defect, reported; not pinned)


def _bad_for(rule):
    neg = st.floats(-1e6, -1e-6).map(repr)
    nonfinite = st.sampled_from(["nan", "inf", "-inf"])
    return {"positive": st.one_of(neg, st.just("0"), nonfinite, NON_NUMBERS),
            "positive_or_inf": st.one_of(neg, st.just("0"), st.sampled_from(["nan", "-inf"]), NON_NUMBERS),
            "nonnegative": st.one_of(neg, nonfinite, NON_NUMBERS),
            "fraction": st.one_of(neg, st.just("0"), st.floats(1.001, 1e6).map(repr), nonfinite, NON_NUMBERS),
            "positive_int": st.one_of(st.integers(-10 ** 6, 0).map(str), st.just("2.5"), NON_NUMBERS),
            "nonnegative_int": st.one_of(st.integers(-10 ** 6, -1).map(str), st.just("1.5"), NON_NUMBERS),
            "seed": st.one_of(st.integers(-10 ** 30, -1).map(str), st.integers(2 ** 32, 2 ** 80).map(str), st.just("1.5"),
                              NON_NUMBERS)}[rule]


BAD_EXAMPLES = {"positive": ["-1", "0", "nan", "inf", "abc"], "positive_or_inf": ["-1", "0", "nan", "-inf", "1,5"],
                "nonnegative": ["-1", "-inf", "nan", "0x"], "fraction": ["-1", "0", "1.5", "nan", ""],
                "positive_int": ["0", "-3", "2.5", "one"], "nonnegative_int": ["-1", "1.5", "-"],
                "seed": ["-1", str(2 ** 32), "1.5", "abc"]}
"""One value of each kind _bad_for draws from, per rule."""


@pytest.mark.parametrize("command, flag, rule, match", NUMBER_OPTIONS, ids=[f"{c}{f}" for c, f, _, _ in NUMBER_OPTIONS])
@settings(FEW, max_examples=1)
@given(data=st.data())
def test_a_bad_number_on_the_command_line_exits_2_naming_the_option(command, flag, rule, match, data):
    extra = ["--control-rate", "500"] if flag == "--dt" else []
    for value in BAD_EXAMPLES[rule] + [data.draw(_bad_for(rule))]:
        refused(command, *extra, f"{flag}={value}", match=match)


# ---------------------------------------------------------------- sampled variants: every one checked before a sweep

U = lambda lo, hi: {"dist": "uniform", "low": lo, "high": hi}


@pytest.mark.parametrize("params, match", [
    ({"gains.alpha": U(0.3, 3.0)}, r"\(9e\)"),  # alpha drawn partly below varrho / 2
    ({"initial.euler[0]": U(0.0, 1.7)}, r"initial\.euler"),  # a roll beyond pi / 2
    ({"gains.kappa_fraction": U(0.5, 1.05)}, r"kappa_fraction"),
])
def test_sampled_variants_outside_the_valid_region_refuse_the_sweep(params, match):
    spec = sw.spec_from_dict({"params": params})
    with pytest.raises(ValueError, match=rf"(\d+) of 300 sampled variants \(seed 3\) are invalid, e.g. variant \d+: .*{match}"), \
            compiled_programs() as compiled:
        sw.run_sweep(spec, 300, 3, SHORT, progress=False)
    assert_no_work_compiled(compiled)
    refused("sweep", "--n", "300", "--seed", "3", "--spec", "{tmp}/s.json", "--t-final", "0.05", "--transient", "0",
            match=rf"of 300 sampled variants .*{match}.*--invalid drop", files={"s.json": {"params": params}})


def test_check_variants_finds_every_invalid_variant_vectorised():
    base, spec = PAPER, sw.spec_from_dict({"params": {"gains.alpha": U(0.3, 3.0), "initial.euler[1]": U(-1.7, 1.7)}})
    bad, rules = sw.check_variants(spec, base, SHORT, 2100, 0, invalid="drop")  # three blocks, the last one padded
    batch = qs.sample_variants(spec, base, jax.random.key(0), jnp.arange(2100))
    one_by_one = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(0, 2100, 7):  # a sample of the variants, each validated alone
            try:
                qs.validate(jax.tree.map(lambda x, i=i: x[i], batch), SHORT)
                one_by_one.append(False)
            except ValueError:
                one_by_one.append(True)
    np.testing.assert_array_equal(bad[::7], one_by_one)
    assert 0 < bad.sum() < 2100 and sum(r["count"] for r in rules) == bad.sum()
    assert {r["rule"].split(" ")[0] for r in rules} == {"gains.alpha", "initial.euler"}


def test_dropped_variants_are_counted_apart_and_left_out_of_the_statistics():
    spec = sw.spec_from_dict({"params": {"initial.euler[0]": U(0.0, 1.8)}})
    cfg = qs.paper_config(t_final=0.2, metrics_start=0.0)
    result = sw.run_sweep(spec, 12, 0, cfg, progress=False, invalid="drop")
    invalid = result.columns["invalid"]
    roll = result.columns["initial.euler[0]"]
    np.testing.assert_array_equal(invalid, roll >= np.pi / 2)  # exactly the rolls beyond pi/2
    s = result.summary
    assert 0 < s["n_invalid"] == invalid.sum() == s["invalid_variants"]["n_invalid"]
    assert s["n_variants"] == 12 - invalid.sum()
    assert s["metrics"]["initial.euler[0]"]["max"] < np.pi / 2
    assert invalid[sw.worst_variants(result.columns, "max_e_z_m", 12)].sum() == 0  # never a "worst" variant


# ---------------------------------------------------------------- the examples, one by one

def test_missing_directory_and_unreadable_files_are_refused():
    for command in ("simulate", "sweep", "tune"):
        refused(command, "--scenario", "{tmp}/nope.json", match=r"scenario file .*nope\.json: no such file")
        refused(command, "--gains", "{tmp}/d", match=r"gains file .* is a directory", files={"d": None})
    refused("sweep", "--spec", "{tmp}/d", match=r"spec file .* is a directory", files={"d": None})
    refused("tune", "--spec", "{tmp}/nope.json", match=r"spec file .* no such file")
    refused("simulate", "--scenario", "{tmp}/b.json", match=r"not a UTF-8 text file", files={"b.json": b"\x80\x81\xfe\x00"})
    refused("simulate", "--scenario", "{tmp}/n.json", match=r"nested too deeply", files={"n.json": "[" * 100000})


def test_an_output_directory_that_cannot_be_made_is_refused_while_parsing():
    for command in ("simulate", "sweep", "tune"):
        refused(command, "--out", "{tmp}/f", match=r"argument --out: .* is a file", files={"f": "x"})
        refused(command, "--out", "{tmp}/f/sub", match=r"argument --out: cannot create .* is a file", files={"f": "x"})
    if Path("/sys").is_dir():  # root may write anywhere else; sysfs refuses new directories to everyone
        refused("simulate", "--out", "/sys/quadswitch_out", match=r"argument --out: cannot write in /sys")


@pytest.mark.parametrize("top", ["5", "null", "[1, 2]", '"x"'])
def test_a_scenario_whose_top_level_is_not_an_object_is_refused(top):
    refused("simulate", "--scenario", "{tmp}/s.json", match=r"must be a JSON object", files={"s.json": top})


@pytest.mark.parametrize("payload, match", [
    ({"config": {"t_final": "5"}}, r"SimConfig\.t_final must be a number; got '5'"),
    ({"config": {"lateral": "false"}}, r"SimConfig\.lateral must be True or False"),
    ({"config": {"save_every": 2.5}}, r"SimConfig\.save_every must be an integer"),
    ({"gains": {"boundary_layer": [0.1, 0.2]}}, r"gains\.boundary_layer has shape \(2,\)"),
    ({"vehicle": {"mass": True}}, r"vehicle\.mass must be a number .*true \(a boolean\)"),
    ({"vehicle": {"mass": "abc"}}, r"vehicle\.mass must be a number .*the string 'abc'"),
    ({"vehicle": {"mass": [[1.5, 1.6], [1.7]]}}, r"vehicle\.mass must be a rectangular"),
    ({"vehicle": {"mass": [1.5, 1.8, 2.0, 2.2]}}, r"vehicle\.mass gives N = 4 .* vehicle\.inertia has 3 row"),
    ({"sensor": {"seed": 2.5}}, r"sensor\.seed must be integers"),
    ({"plant_schedule": {"switch_times": [10], "subsystems": [True, 2]}}, r"plant_schedule\.subsystems"),
    ({"baseline": {"kp": -1}}, r"baseline\.kp"),
])
def test_scenario_values_are_parsed_by_type_and_shape(payload, match):
    refused("simulate", "--scenario", "{tmp}/s.json", match=match, files={"s.json": payload})


@pytest.mark.parametrize("spec, match", [
    ({"params": {"vehicle.mass": {"dist": "uniform", "low": 1.0, "high": 1.2, "relative": "false"}}},
     r"params\['vehicle\.mass'\]\.relative must be true or false .*the string 'false'"),
    ({"schedule": {"dwell_time": 10, "max_switches": 2.7}}, r"schedule\.max_switches must be an integer; got 2\.7"),
    ({"schedule": {"dwell_time": 10, "require_adt": 1}}, r"schedule\.require_adt must be true or false"),
    ({"payload": {"airframe_mass": 1.5, "airframe_inertia": [1e-5, 1e-5, 2e-5],
                  "payloads": [{"mass": 0.1, "phases": [1.5]}]}}, r"payloads\[0\]\.phases must be integers"),
    ({"settle_band": [1, 2]}, r"settle_band must be 4 numbers"),
    ({"schedule": 5}, r"schedule must be a JSON object"),
])
def test_spec_values_are_parsed_by_type(spec, match):
    refused("sweep", "--n", "4", "--spec", "{tmp}/s.json", match=match, files={"s.json": spec})


def test_a_leaf_given_whole_and_by_entries_is_refused_naming_both():
    """vehicle.mass and vehicle.mass[0] in one spec: neither would say which wins (either order)."""
    for params in ({"vehicle.mass": U(1.0, 1.2), "vehicle.mass[0]": U(1.0, 1.1)},
                   {"vehicle.mass[0]": U(1.0, 1.1), "vehicle.mass": U(1.0, 1.2)}):
        with pytest.raises(ValueError, match=r"overlaps 'vehicle\.mass' given (whole|by entries).*not both"):
            sw.validate_spec(sw.spec_from_dict({"params": params}), PAPER, SHORT, probe=0)
    with pytest.raises(ValueError, match=r"'vehicle\.mass\[1\]' is given twice"):
        sw.validate_spec(sw.SweepSpec(params=(("vehicle.mass[1]", sw.Dist("uniform", low=1.0, high=1.2)),) * 2), PAPER, SHORT,
                         probe=0)
    entries = {"vehicle.mass[0]": U(1.0, 1.1), "vehicle.mass[2]": U(1.0, 1.1)}  # distinct entries stay fine
    sw.validate_spec(sw.spec_from_dict({"params": entries}), PAPER, SHORT, probe=0)


def test_a_numpy_scalar_config_value_is_the_number_it_holds():
    """paper_config(dt=np.float32(1e-3)) runs: the NumPy scalar becomes the Python number it holds."""
    config = qs.paper_config(dt=np.float32(1e-3), t_final=np.float64(0.05), save_every=np.int64(5))
    assert type(config.dt) is float and type(config.save_every) is int and config.dt == float(np.float32(1e-3))
    qs.validate_config(config)
    assert config == qs.paper_config(dt=float(np.float32(1e-3)), t_final=0.05, save_every=5)


def test_the_python_api_refuses_what_the_files_refuse():
    with pytest.raises(ValueError, match=r"SimConfig\.t_final must be a number"):
        qs.simulate(PAPER, dataclasses.replace(SHORT, t_final="5"))
    with pytest.raises(ValueError, match=r"gains\.boundary_layer has shape \(2,\)"):
        qs.simulate(dataclasses.replace(PAPER, gains=dataclasses.replace(PAPER.gains, boundary_layer=jnp.array([0.1, 0.2]))), SHORT)
    with pytest.raises(ValueError, match=r"vehicle\.mass must be real numbers; got dtype bool"):
        qs.validate(dataclasses.replace(PAPER, vehicle=dataclasses.replace(PAPER.vehicle, mass=jnp.ones(3, bool))), SHORT)
    with pytest.raises(ValueError, match=r"relative must be True or False"):
        sw.validate_spec(sw.SweepSpec(params=(("vehicle.mass", sw.Dist("uniform", low=1.0, high=1.2, relative="false")),)),
                         PAPER, SHORT)
    with pytest.raises(ValueError, match=r"schedule\.max_switches must be an integer"):
        sw.validate_spec(sw.SweepSpec(schedule=sw.ScheduleSpec(dwell_time=10.0, max_switches=2.7)), PAPER, SHORT)
    for seed in (True, -1, 2 ** 32, 2 ** 70):
        with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\*\*32\)"):
            sw.run_sweep(sw.SweepSpec(), 2, seed, SHORT, progress=False)


@pytest.mark.parametrize("group, field, one, values", [
    ("vehicle", "mass", [1.5, -1.0, 2.0], [[1.5, 1.8, 2.0], [1.5, -1.0, 2.0]]),
    ("gains", "alpha", np.zeros((3, 4)), np.zeros((2, 3, 4))),
])
def test_rollout_and_rollout_batch_validate_the_values_they_can_see(group, field, one, values):
    def scenario(v):
        return dataclasses.replace(PAPER, **{group: dataclasses.replace(getattr(PAPER, group), **{field: jnp.asarray(v)})})

    with pytest.raises(ValueError, match=rf"{group}\.{field}"):
        qs.rollout_batch(scenario(values), SHORT, PAPER)  # concrete values: validated, not run as diverged
    with pytest.raises(ValueError, match=rf"{group}\.{field}"):
        qs.rollout(scenario(one), SHORT)
    mixed = dataclasses.replace(PAPER, vehicle=dataclasses.replace(PAPER.vehicle, mass=jnp.full((2, 3), 1.5)),
                                gains=dataclasses.replace(PAPER.gains, k1=jnp.full((3, 3, 4), 120.0)))
    with pytest.raises(ValueError, match=r"rollout_batch: batched leaves differ in length"):
        qs.rollout_batch(mixed, SHORT, PAPER)


@pytest.mark.parametrize("args, match", [
    (("tune", "--dt", "0"), r"SimConfig\.dt"), (("tune", "--eval-every", "0"), r"TuneSettings\.eval_every"),
    (("tune", "--lr", "-1"), r"learning_rate"), (("tune", "--lr", "nan"), r"learning_rate"),
    (("tune", "--clip", "-1"), r"clip_norm"), (("tune", "--cvar-fraction", "0"), r"cvar_fraction"),
    (("tune", "--cvar-fraction", "2"), r"cvar_fraction"), (("tune", "--patience", "-1"), r"patience"),
    (("tune", "--seed", "-1"), r"--seed"), (("tune", "--seed", str(2 ** 70)), r"--seed"),
    (("sweep", "--n", "4", "--seed", str(2 ** 70)), r"--seed"), (("sweep", "--n", "4", "--seed", str(2 ** 32 + 5)), r"--seed"),
    (("sweep", "--n", "4", "--worst-metric", "max_ez"), r"--worst-metric 'max_ez' is not a column"),
    (("tune", "--pareto", "3", "--n-test", "0"), r"--pareto needs a held-out verdict"),
    (("simulate", "--dt", "0", "--control-rate", "500"), r"SimConfig\.dt"),
    (("simulate", "--t-final", "1e308"), r"fewer than 2\*\*31 steps"),
])
def test_every_argument_is_checked_before_any_work(args, match):
    refused(*args, match=match)


@pytest.mark.parametrize("field, value", [("learning_rate", -1.0), ("learning_rate", math.nan), ("clip_norm", -1.0),
                                          ("cvar_fraction", 0.0), ("cvar_fraction", 2.0), ("patience", -1), ("seed", -1),
                                          ("seed", 2 ** 40)])
def test_tune_refuses_bad_settings_before_any_work(field, value):
    settings_ = dataclasses.replace(tune.TuneSettings(n_train=2, n_val=2, n_test=0, batch_size=2, steps=1), **{field: value})
    with pytest.raises(ValueError, match=rf"TuneSettings\.{field}"), compiled_programs() as compiled:
        tune.tune(PAPER, SHORT, settings_, progress=False, step_check=False, plots=False)
    assert_no_work_compiled(compiled)


def test_tune_refuses_pools_with_invalid_variants_before_any_work():
    spec = sw.spec_from_dict({"params": {"initial.euler[0]": U(0.0, 1.7)}})
    with pytest.raises(ValueError, match=r"of 64 variants of the tuner's train pool \(seed 0\) are invalid"), \
            compiled_programs() as compiled:
        tune.tune(PAPER, SHORT, tune.TuneSettings(), spec=spec, progress=False, step_check=False, plots=False)
    assert_no_work_compiled(compiled)


LAST_REFUSALS = [  # (command, arguments, files, the message): each command's last check before its work
    ("simulate", ("--scenario", "{tmp}/s.json"), {"s.json": {"actuator": {"thrust_max": 30.0}}},
     r"scenario\.actuator sets \['thrust_max'\] but SimConfig\.actuation='ideal' would ignore"),  # validate_options
    ("sweep", ("--n", "300", "--seed", "3", "--spec", "{tmp}/s.json"), {"s.json": {"params": {"gains.alpha": U(0.3, 3.0)}}},
     r"of 300 sampled variants \(seed 3\) are invalid.*\(9e\)"),  # every variant checked (check_variants)
    ("sweep", ("--n", "4", "--worst-metric", "max_ez"), None, r"--worst-metric 'max_ez' is not a column"),  # after them
    ("tune", ("--spec", "{tmp}/s.json"), {"s.json": {"params": {"initial.euler[0]": U(0.0, 1.7)}}},
     r"of 64 variants of the tuner's train pool \(seed 0\) are invalid"),  # every variant of the pools (check_pools)
    ("tune", ("--scenario", "{tmp}/s.json"),
     {"s.json": {"gains": {"alpha": 0.3}}}, r"gains\.alpha violates \(9e\)"),  # the starting gains
]


@pytest.mark.parametrize("i", range(len(LAST_REFUSALS)), ids=[f"{c}-{i}" for i, (c, *_) in enumerate(LAST_REFUSALS)])
def test_each_command_refuses_before_it_compiles_its_work(i):
    """simulate, sweep and tune at their last refusal before any work, on a horizon no other test compiles
    (0.037 s, 0.039 s, ...: every program of the run is a new one, never in this process's caches): nothing
    is compiled but the validation's programs (a rollout, block, loss or Jacobian compiled first would be)."""
    command, args, files, match = LAST_REFUSALS[i]
    transient = () if command == "simulate" else ("--transient", "0")  # a sweep's or tune's horizon must outlast it
    refused(command, "--t-final", f"{0.037 + 0.002 * i:.3f}", *transient, *args, match=match, files=files)
