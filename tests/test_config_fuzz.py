"""Fuzz test of the job loader: whatever a job file holds, the answer is a Job or one line.

Starting from the shipped job files, hypothesis replaces the value at a key path of the
schema (every key of every section, read from the section parsers through
:mod:`hpc_mca.config.schema`, not a copied list) by a value of the wrong type, magnitude or
shape, deletes it, or adds an unknown key; other examples damage the text itself (empty,
non-UTF-8, truncated, random characters). ``parse_job`` must return a Job or raise a
:class:`JobError` whose message is one line and names a key; a Job must then go through the
size check (``check_fits``) with a JobError at most. A smaller set runs ``hpc-mca check
--no-calibrate`` on mutated files in a subprocess: exit 0 or 2, one ``error:`` line, no
traceback.

The default tests are derandomized (the same examples on every run, so CI does not flake
on a new find) and take ~25 s with the CLI cases; the ``slow`` ones (~25 s) draw 1500 new
random examples each run: a failure there is a real find, and hypothesis prints the
example to reproduce it.
"""
import copy
import datetime as dt
import glob
import math
import os
import re
import tomllib

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import ROOT, run_cli

from hpc_mca.config import Job, JobError, parse_job
from hpc_mca.config.schema import ARRAYS, generic_paths
from hpc_mca.config.sizes import check_fits

SHIPPED = sorted(glob.glob(os.path.join(ROOT, "jobs", "*.toml"))) + \
    [os.path.join(ROOT, "hpc_mca", "jobs", "default.toml")]
TEXTS = {os.path.basename(p): open(p, encoding="utf-8").read() for p in SHIPPED}
DATA = {name: tomllib.loads(text) for name, text in TEXTS.items()}
PATHS = generic_paths()
DELETE = object()
UNKNOWN = object()

FAST = settings(max_examples=400, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])
LONG = settings(max_examples=1500, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])

special = st.sampled_from([0, -1, 1, 0.0, -0.0, -1.0, 1e-320, 5e-324, 1e-300, 1e300, 1e308,
                           -1e308, 2**63 - 1, 2**63, -2**63 - 1, 2**80, math.nan, math.inf,
                           -math.inf, 0.5, 0.8, 1.0, 16, 17])
scalars = st.one_of(special, st.text(max_size=6), st.booleans(),
                    st.integers(-2**70, 2**70), st.floats(),
                    st.just(dt.datetime(2020, 1, 1)), st.just(dt.date(2020, 1, 1)))
values = st.one_of(
    scalars,
    st.lists(scalars, max_size=3),
    st.dictionaries(st.sampled_from(["type", "value", "amplitude", "frequency", "t", "zz"]),
                    scalars, max_size=3),
    st.just({"type": "ricker"}), st.just([[1.0, 2.0]]), st.just([{}]), st.just({}),
    st.just(DELETE), st.just(UNKNOWN))


def _set(data, generic, index, value):
    """Put ``value`` at the generic key path (``[]`` -> ``[index]``, wrapped to the
    entries present; a missing table or entry is created) of a copy of ``data``; returns
    (copy, concrete path)."""
    new = copy.deepcopy(data)
    parts = generic.split(".")
    node, path = new, []
    for k, part in enumerate(parts):
        last = k == len(parts) - 1
        name = part[:-2] if part.endswith("[]") else part
        if part.endswith("[]"):
            arr = node.get(name)
            if not isinstance(arr, list) or not arr or not all(isinstance(e, dict) for e in arr):
                arr = node[name] = [{}]
            i = index % (len(arr) + 1)
            if i == len(arr):
                arr.append(copy.deepcopy(arr[0]))
            path.append(f"{name}[{i}]")
            if last:
                arr[i] = value
                return new, ".".join(path)
            node = arr[i]
            continue
        path.append(name)
        if last:
            if value is DELETE:
                node.pop(name, None)
            elif value is UNKNOWN:
                node[name + "_zz"] = 1.0
            else:
                node[name] = value
            return new, ".".join(path)
        if not isinstance(node.get(name), dict):
            node[name] = {}
        node = node[name]
    return new, ".".join(path)


def _check_answer(text, source="fuzz.toml", expect_key=True):
    """parse_job answers with a Job or a one-line JobError naming a key; a Job then goes
    through the size check with at most a JobError."""
    try:
        job = parse_job(text, source=source)
    except JobError as err:
        msg = str(err)
        assert "\n" not in msg and "\r" not in msg and msg.startswith(f"{source}: "), msg
        if expect_key:
            assert err.key is not None and f": {err.key}" in msg, msg
        return msg
    assert isinstance(job, Job)
    job.describe()
    for force in (False, True):
        try:
            check_fits(job, 2, force=force, available=(2**62, "test"))
        except JobError as err:
            assert "\n" not in str(err) and err.key is not None, str(err)
    return None


def _mutate_and_check(name, generic, index, value):
    data, path = _set(DATA[name], generic, index, value)
    try:
        text = tomli_w.dumps(data)
    except (TypeError, ValueError):
        return                                     # not representable in TOML at all
    _check_answer(text)


@FAST
@given(name=st.sampled_from(sorted(DATA)), generic=st.sampled_from(PATHS),
       index=st.integers(0, 3), value=values)
def test_any_value_at_any_key(name, generic, index, value):
    _mutate_and_check(name, generic, index, value)


@pytest.mark.slow
@LONG
@given(name=st.sampled_from(sorted(DATA)), generic=st.sampled_from(PATHS),
       index=st.integers(0, 3), value=values)
def test_any_value_at_any_key_long(name, generic, index, value):
    _mutate_and_check(name, generic, index, value)


SPECIALS = [0, -1, 0.0, -0.0, 1e-320, 1e-300, 1e300, 1e308, -1e308, 2**63, 2**80, math.nan,
            math.inf, -math.inf, "text", "", True, [1.0, 2.0], [], {"type": "ramp"}, {},
            dt.date(2020, 1, 1), DELETE, UNKNOWN]
SWEEP_JOBS = ("default.toml", "lamb_hybrid.toml", "friction.toml")


@pytest.mark.parametrize("generic", PATHS)
def test_every_key_with_every_special_value(generic):
    # the systematic part: each key of the schema, in three shipped jobs (grid only is
    # covered by lamb_hybrid's grid blocks), gets each wrong type / magnitude / shape
    for name in SWEEP_JOBS:
        for value in SPECIALS:
            _mutate_and_check(name, generic, 0, value)


def test_every_schema_key_is_exercised():
    # the generated paths come from the parsers: every section and every key of each
    assert {p.split(".")[0].rstrip("[]") for p in PATHS} >= set(ARRAYS) | {"time", "mca"}
    assert "blocks[].contact.wavelength" in PATHS and "boundaries[].ty.frequency" in PATHS
    assert len(PATHS) > 100


@st.composite
def damaged_texts(draw):
    text = TEXTS[draw(st.sampled_from(sorted(TEXTS)))]
    raw = text.encode()
    kind = draw(st.sampled_from(["empty", "truncate", "insert", "bytes", "latin1", "dup"]))
    if kind == "empty":
        return draw(st.sampled_from([b"", b"\n", b"# nothing\n", b"\xef\xbb\xbf"]))
    at = draw(st.integers(0, len(raw)))
    if kind == "truncate":
        return raw[:at]
    if kind == "insert":
        return raw[:at] + draw(st.text(min_size=1, max_size=4)).encode() + raw[at:]
    if kind == "bytes":
        return raw[:at] + draw(st.binary(min_size=1, max_size=4)) + raw[at:]
    if kind == "latin1":
        return raw[:at] + b"\xe9\xff" + raw[at:]
    first = text.splitlines(keepends=True)
    line = draw(st.integers(0, max(len(first) - 1, 0)))
    return "".join(first[:line + 1] + first[line:]).encode()     # a line twice


@FAST
@given(raw=damaged_texts())
def test_damaged_text(raw):
    # file-level problems (syntax, UTF-8) name no key; everything else must
    msg = _check_answer(raw, expect_key=False)
    if msg is not None and not re.search(r"TOML syntax error|not valid UTF-8", msg):
        assert re.match(r"fuzz\.toml: [A-Za-z_]", msg), msg


@pytest.mark.slow
@LONG
@given(raw=damaged_texts())
def test_damaged_text_long(raw):
    _check_answer(raw, expect_key=False)


# ------------------------------------------------------------------ the CLI
def _text(name, old=None, new=None):
    text = TEXTS[name]
    if old is not None:
        assert old in text, (name, old)
        text = text.replace(old, new, 1)
    return text


CLI_CASES = [
    ("unchanged", lambda: _text("default.toml"), 0, None),
    ("string_courant", lambda: _text("lamb_grid.toml", "courant = 0.5", 'courant = "0.5"'), 2,
     None),
    ("subnormal_cell", lambda: _text("lamb_grid.toml", "cell = 0.001", "cell = 1e-320"), 2,
     None),
    ("tiny_density", lambda: _text("lamb_grid.toml", "density = 7800.0", "density = 5e-324"),
     2, None),
    ("int_beyond_64_bits", lambda: _text("lamb_grid.toml", "[time]", "[time]\nsteps = "
                                         + str(2**70)).replace("end = ", "# end = "), 2, None),
    ("unknown_key", lambda: _text("friction.toml", "[checkpoint]", "[checkpoint]\nevery_stepz = 1"),
     2, None),
    ("empty", lambda: "", 2, None),
    ("not_utf8", lambda: _text("default.toml").encode() + b"\xff\xfe", 2, None),
    ("syntax", lambda: _text("default.toml")[:200], 2, None),
    ("absurd_grid_cell", lambda: _text("lamb_grid.toml", "cell = 0.001", "cell = 1e-7"), 2,
     None),
    ("absurd_automata", lambda: _text("lamb_mca.toml", "cell = 0.001", "cell = 1e-6"), 2,
     None),
]


@pytest.mark.parametrize("name, make, code, xfail", CLI_CASES,
                         ids=[c[0] for c in CLI_CASES])
def test_cli_check_on_mutated_files(tmp_path, request, name, make, code, xfail):
    if xfail:
        request.applymarker(pytest.mark.xfail(strict=False, reason=xfail))
    text = make()
    path = tmp_path / "job.toml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    res = run_cli(["check", "--no-calibrate", str(path)], cwd=tmp_path, timeout=120)
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    assert res.returncode == code, res.stdout + res.stderr[-2000:]
    if code == 2:
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
