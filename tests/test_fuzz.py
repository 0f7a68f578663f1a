"""A property-based fuzz test of the scenario loader and the CLI.

Hypothesis mutates the shipped scenarios (changes, deletes and retypes fields,
puts in NaN, inf, huge and tiny numbers, unknown keys), edits their text line
by line, and feeds random bytes, deep nesting and random command lines.  The
CLI runs in-process, validate-only (`--check`: the scenario, its waypoints'
reachability and --out, nothing run, nothing written), each call under a
watchdog.  It must never raise (no traceback), never hang, exit only with 0 or
2, and with 2 print exactly one "dualarm: error: ..." line.  A few valid
mutations are also run for real, briefly, to the end.

The fuzz is deterministic by default (Hypothesis' derandomize: the same examples
every run, so CI does not depend on luck).  DUALARM_FUZZ=N runs a randomized fuzz
with N times the examples (e.g. DUALARM_FUZZ=20), a new draw every run.
"""

import copy
import dataclasses
import os
import signal
import typing
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dualarm_drake.app.cli import main
from dualarm_drake.app.scenario import SCENARIO_DIR, Scenario, shipped_scenarios

# A bound per CLI call: a check takes < 1 s and an invalid input milliseconds, but the first
# call after a source change compiles the numba laws (about 35 s, more on a loaded machine).
WATCHDOG_S = 300.0
SHIPPED_TEXT = {name: (SCENARIO_DIR / f"{name}.yaml").read_text() for name in shipped_scenarios()}
class _TagLoader(yaml.SafeLoader):
    """Reads Drake's schema tags (!Rpy, !AngleAxis) as plain mappings: the fuzz mutates values, not tags."""


_TagLoader.add_multi_constructor("!", lambda loader, suffix, node: loader.construct_mapping(node, deep=True))
SHIPPED = {name: yaml.load(text, Loader=_TagLoader) for name, text in SHIPPED_TEXT.items()}
# DUALARM_FUZZ=N: randomized, N times the examples; unset: derandomized (the same examples each run).
_RANDOM_SCALE = int(os.environ.get("DUALARM_FUZZ", "0") or 0)
FUZZ = settings(deadline=None, database=None, suppress_health_check=list(HealthCheck),
                derandomize=_RANDOM_SCALE == 0)


def fuzz(max_examples: int) -> settings:
    """The fuzz settings with `max_examples` (times DUALARM_FUZZ when set)."""
    return settings(FUZZ, max_examples=max_examples * max(1, _RANDOM_SCALE))


def _field_paths(tp, prefix=()):
    """Every field path of the scenario schema (("station", "object", "mass"), ...), into
    Drake's config structs (station.plant_config, simulator_config) and optional sections too."""
    if dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp)
    else:  # a Drake config struct: its __fields__
        hints = {f.name: f.type for f in getattr(tp, "__fields__", ())}
    paths = []
    for name, hint in hints.items():
        path = prefix + (name,)
        paths.append(path)
        if typing.get_origin(hint) is typing.Union:
            hint = [a for a in typing.get_args(hint) if a is not type(None)][0]
        if dataclasses.is_dataclass(hint) or hasattr(hint, "__fields__"):
            paths += _field_paths(hint, path)
    return paths


FIELDS = _field_paths(Scenario)
NAMES = sorted({p[-1] for p in FIELDS})

SPECIAL = [0.0, -0.0, 5e-324, 1e-300, -1e-300, 1e-7, 1e-3, 0.5, 1.0, 2.0, -1.0, 1e9, 1e300, -1e300,
           1.7976931348623157e308, float("nan"), float("inf"), float("-inf"), 10**30, -(10**19), 2**63, 0, 1, 14]
scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(SPECIAL),
    st.integers(min_value=-(10**25), max_value=10**25),
    st.booleans(),
    st.none(),
    st.text(max_size=12),
    st.sampled_from(["pd", "filtered", "posture", "none", "dynamic", "warn", "error", "../x", "", "package://nope.yaml"]),
)
values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=16) | st.dictionaries(st.sampled_from(NAMES) | st.text(max_size=6), inner,
                                                                  max_size=4),
    max_leaves=24,
)


def _paths(node, prefix=()):
    """Every path into a parsed YAML document (keys and list indices)."""
    out = [prefix]
    if isinstance(node, dict):
        for k, v in node.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _paths(v, prefix + (i,))
    return out


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _set(doc, path, value):
    """Sets doc[path] = value, making the mappings on the way (a list index past the end appends)."""
    node = doc
    for k in path[:-1]:
        if isinstance(node, dict):
            if not isinstance(node.get(k), (dict, list)):
                node[k] = {}
            node = node[k]
        elif isinstance(node, list) and isinstance(k, int) and k < len(node):
            node = node[k]
        else:
            return doc
    last = path[-1]
    if isinstance(node, dict):
        node[last] = value
    elif isinstance(node, list) and isinstance(last, int):
        if last < len(node):
            node[last] = value
        else:
            node.append(value)
    return doc


@st.composite
def mutated_scenarios(draw):
    """A shipped scenario with 1-4 mutations: set a field (known or new) to any value,
    delete one, retype one, scale a number by a huge, tiny, NaN or inf factor."""
    doc = copy.deepcopy(SHIPPED[draw(st.sampled_from(sorted(SHIPPED)))])
    doc["replay"] = False
    for _ in range(draw(st.integers(1, 4))):
        existing = [p for p in _paths(doc) if p]
        op = draw(st.sampled_from(["set-known", "set-existing", "delete", "retype", "scale", "unknown"]))
        if op == "set-known":
            doc = _set(doc, draw(st.sampled_from(FIELDS)), draw(values))
        elif op == "set-existing" and existing:
            doc = _set(doc, draw(st.sampled_from(existing)), draw(values))
        elif op == "delete" and existing:
            path = draw(st.sampled_from(existing))
            del _get(doc, path[:-1])[path[-1]]
        elif op == "retype" and existing:
            path = draw(st.sampled_from(existing))
            v = _get(doc, path)
            doc = _set(doc, path, draw(st.sampled_from([str(v), [v], {"value": v}, None])))
        elif op == "scale":
            numbers = [p for p in existing if isinstance(_get(doc, p), (int, float)) and not isinstance(_get(doc, p),
                                                                                                     bool)]
            if numbers:
                path = draw(st.sampled_from(numbers))
                factor = draw(st.sampled_from([0.0, -1.0, 1e-12, 1e12, 1e300, float("nan"), float("inf"), 1.001]))
                doc = _set(doc, path, _get(doc, path) * factor)
        elif op == "unknown":
            where = draw(st.sampled_from([(), ("station",), ("controller",), ("clik",), ("station", "object")]))
            doc = _set(doc, where + (draw(st.text(min_size=1, max_size=8)),), draw(scalars))
    return yaml.safe_dump(doc, allow_unicode=True)


@st.composite
def edited_texts(draw):
    """A shipped scenario's text with lines deleted, duplicated, re-indented or cut,
    or a token replaced (duplicate keys, broken indentation, tags, stray characters)."""
    lines = SHIPPED_TEXT[draw(st.sampled_from(sorted(SHIPPED_TEXT)))].splitlines()
    for _ in range(draw(st.integers(1, 4))):
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["delete", "duplicate", "indent", "cut", "insert", "token"]))
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "indent":
            lines[i] = " " * draw(st.integers(0, 5)) + lines[i].lstrip()
        elif op == "cut":
            lines[i] = lines[i][: draw(st.integers(0, len(lines[i])))]
        elif op == "insert":
            lines.insert(i, draw(st.text(max_size=30)))
        else:
            token = draw(st.sampled_from(["!Rpy", "!AngleAxis {}", "{", "[", "]", "*a", "&a", ":", "- ", "? ", ".nan",
                                          "-.inf", "1e999", "0x10", "~", "'", '"', "\t", "%YAML 1.1", "---", "..."]))
            j = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:j] + token + lines[i][j:]
    return "\n".join(lines) + "\n"


class Hang(BaseException):
    """The watchdog fired: a CLI call ran longer than WATCHDOG_S."""


def _alarm(signum, frame):
    raise Hang(f"no answer within {WATCHDOG_S} s")


def _cli(argv, capsys):
    """main(argv) under the watchdog: (exit code, stdout, stderr)."""
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, WATCHDOG_S)
    try:
        code = main(argv)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    out, err = capsys.readouterr()
    return code, out, err


def _assert_clean(code, err, allowed=(0, 2)):
    assert code in allowed, (code, err)
    if code == 2:
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("dualarm: error: "), err
    assert "Traceback" not in err


def _check_file(tmp_path, capsys, content):
    path = tmp_path / "fuzz.yaml"
    path.write_bytes(content) if isinstance(content, bytes) else path.write_text(content, encoding="utf-8",
                                                                                 errors="surrogatepass")
    out = tmp_path / "out"
    code, _, err = _cli(["simulate", str(path), "--check", "--out", str(out)], capsys)
    _assert_clean(code, err)
    assert not out.exists()  # validate-only writes nothing
    return code, err


@fuzz(80)
@given(text=mutated_scenarios())
def test_fuzz_mutated_scenarios(tmp_path_factory, capsys, text):
    _check_file(tmp_path_factory.mktemp("fuzz"), capsys, text)


@fuzz(60)
@given(text=edited_texts())
def test_fuzz_edited_scenario_texts(tmp_path_factory, capsys, text):
    _check_file(tmp_path_factory.mktemp("fuzz"), capsys, text)


@fuzz(100)
@given(content=st.binary(max_size=3000) | st.text(max_size=300))
def test_fuzz_random_bytes(tmp_path_factory, capsys, content):
    _check_file(tmp_path_factory.mktemp("fuzz"), capsys, content)


@fuzz(20)
@given(depth=st.integers(65, 20000), style=st.sampled_from(["flow-list", "flow-map", "block-list", "mixed"]))
def test_fuzz_deep_nesting(tmp_path_factory, capsys, depth, style):
    if style == "flow-list":
        text = "name: " + "[" * depth + "]" * depth
    elif style == "flow-map":
        text = "station: " + "{a: " * depth + "1" + "}" * depth
    elif style == "block-list":
        depth = min(depth, 1500)  # block nesting costs depth^2 characters
        text = "".join(" " * i + "-\n" for i in range(depth))
    else:
        text = "controller:\n  kp: " + "[{x: " * depth + "1" + "}]" * depth
    code, err = _check_file(tmp_path_factory.mktemp("fuzz"), capsys, text + "\n")
    assert code == 2 and "nested deeper than" in err


STATION_FIELDS = [p[1:] for p in FIELDS if p[0] == "station" and len(p) > 1]


@fuzz(40)
@given(changes=st.lists(st.tuples(st.sampled_from(STATION_FIELDS), values), min_size=1, max_size=3))
def test_fuzz_hold_configs(tmp_path_factory, capsys, changes):
    """`dualarm hold --config` with station configs of random fields and values."""
    tmp = tmp_path_factory.mktemp("hold")
    doc = {}
    for path, value in changes:
        doc = _set(doc, path, value)
    (tmp / "c.yaml").write_text(yaml.safe_dump(doc, allow_unicode=True))
    code, _, err = _cli(["hold", "--config", str(tmp / "c.yaml"), "--out", str(tmp / "out"), "--check"], capsys)
    _assert_clean(code, err)
    assert not (tmp / "out").exists()


FLAGS = ["--duration", "--max-duration", "--max-ticks", "--max-log-samples", "--analytic-checks", "--out",
         "--overwrite", "--no-replay", "--config", "--check", "--frob", "-x"]
flag_values = st.one_of(st.sampled_from(["0", "-1", "nan", "inf", "-inf", "1e308", "1e-300", "0.01", "2", "600",
                                         "1e6", "warn", "error", "maybe", "", "/dev/null", "/proc/x", "..", "/",
                                         "a\0b", "x" * 300]),
                        st.text(max_size=10), st.floats().map(repr))


@fuzz(60)
@given(command=st.sampled_from(["simulate", "hold"]), scenario=st.sampled_from(sorted(SHIPPED) + ["nope", "", "/"]),
       extra=st.lists(st.one_of(st.sampled_from(FLAGS), flag_values), max_size=6))
def test_fuzz_command_lines(tmp_path_factory, capsys, monkeypatch, command, scenario, extra):
    """Random flags and values after a validate-only command (--check last, so it always holds)."""
    tmp = tmp_path_factory.mktemp("cli")
    monkeypatch.chdir(tmp)
    argv = [command] + ([scenario] if command == "simulate" else []) + extra + ["--check"]
    code, _, err = _cli(argv, capsys)
    _assert_clean(code, err)


@st.composite
def mild_mutations(draw):
    """A shipped scenario with small changes that mostly keep it valid: a number
    scaled by 0.5-2, an optional section or the description dropped, a new name."""
    doc = copy.deepcopy(SHIPPED[draw(st.sampled_from(sorted(SHIPPED)))])
    for _ in range(draw(st.integers(1, 3))):
        numbers = [p for p in _paths(doc) if p and isinstance(_get(doc, p), float)]
        op = draw(st.sampled_from(["scale", "drop", "rename"]))
        if op == "scale" and numbers:
            path = draw(st.sampled_from(numbers))
            doc = _set(doc, path, _get(doc, path) * draw(st.floats(0.5, 2.0)))
        elif op == "drop":
            optional = [k for k in ("description", "clik", "waypoints", "log_period") if k in doc]
            if optional:
                del doc[draw(st.sampled_from(optional))]
        else:
            doc["name"] = draw(st.from_regex(r"[a-z][a-z0-9_.-]{0,12}", fullmatch=True))
    return yaml.safe_dump(doc)


@fuzz(3)
@given(text=mild_mutations())
def test_fuzz_valid_mutations_run_to_the_end(tmp_path_factory, capsys, text):
    """The mutations that pass the check, run for 0.02 s: exit 0, or 1 when the
    simulation itself fails (the cause in metrics.json), 3 if a safety monitor trips;
    never a traceback; exit 2 writes nothing."""
    tmp = tmp_path_factory.mktemp("run")
    path = tmp / "fuzz.yaml"
    path.write_text(text)
    out = tmp / "out"
    code, _, err = _cli(["simulate", str(path), "--out", str(out), "--duration", "0.02", "--no-replay"], capsys)
    _assert_clean(code, err, allowed=(0, 1, 2, 3))
    if code == 2:
        assert not out.exists()
    else:
        assert (out / "metrics.json").is_file() and (out / "logs.npz").is_file()


def test_shipped_scenarios_pass_the_check(tmp_path, capsys):
    for name in sorted(SHIPPED):
        code, out, err = _cli(["simulate", name, "--check", "--out", str(tmp_path / name)], capsys)
        assert code == 0 and "valid" in out, err
    assert not any(Path(tmp_path).iterdir())


@pytest.mark.parametrize("argv", [["--help"], ["simulate", "--help"]])
def test_help_returns_zero(argv, capsys):
    assert _cli(argv, capsys)[0] == 0
