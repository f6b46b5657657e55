"""Bad input, tried broadly: Hypothesis mutates valid specs and flags, and every mutation must end
with exit 2 and one line naming the entry, no traceback, nothing written in the output folder.

The valid starting points are the shipped specs (sweeps/quick.toml, sweeps/tune.toml,
sweeps/sysid.toml), the user's-MJCF spec of the tests (tests/data/user_vehicle.toml) and a
``[variants]`` study. A mutation changes one entry to a value that no spec may hold (another
type, NaN or an infinity, a sign or size out of range, an empty list, an unknown name or key, a
table where a value belongs), breaks the file (malformed TOML, binary garbage, a malformed MJCF,
a map naming parts the model lacks) or points ``--out`` at a file or an unwritable place. The
commands run in this process (``cli.main``) with every compute entry replaced by a tripwire, so a
mutation that was accepted fails the test by name instead of running a sweep.

Examples per test: ``EXAMPLES`` (sweep and tune specs 1,000, sysid specs 300, ``quadarm run`` flags
200, the Python API 200), derandomized: the same examples on every run, so CI is reproducible.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
import tempfile
import tomllib
from pathlib import Path

import hypothesis  # the [test] extra: a missing one fails here, never skips
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mjx_quadarm
from mjx_quadarm import cli, commands
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.sweep import engine
from mjx_quadarm.tune import run as tuner

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"
EXAMPLES = {"spec": 1000, "sysid": 300, "run": 200, "api": 200}
UNKNOWN_KEY = "unknown_key_zq"

STUDY = (ROOT / "sweeps" / "quick.toml").read_text().split("[[experiment]]")[0] + """
[[experiment]]
name = "e"
scenario = "square"
controllers = ["pd", "mcg/coop"]
m_p = [0.24]
l_p = [1.15]
speed = [1.5]
horizon_s = 4.05

[variants]
ours = {}
spring = { cable = "spring", cable_stiffness = 500.0, cable_damping = 0.0 }
"""

BASES = {  # name: (command, spec text, files beside it)
    "quick": ("sweep", (ROOT / "sweeps" / "quick.toml").read_text(), {}),
    "tune": ("tune", (ROOT / "sweeps" / "tune.toml").read_text(), {}),
    "mjcf": ("sweep", (DATA / "user_vehicle.toml").read_text(), {"user_vehicle.xml": DATA / "user_vehicle.xml"}),
    "study": ("sweep", STUDY, {}),
}
SYSID = (ROOT / "sweeps" / "sysid.toml").read_text()

# Entries whose domain takes the mutation (so the mutation is not an error there); every other
# entry must refuse it. Negative: seeds of the Monte-Carlo draws are any integer.
NEGATIVE_OK = {"base_seed"}
# A value x 1e9 is out of range for these (grids too big for memory, sigmas that make masses
# negative, horizons past every scenario, payloads no vehicle lifts).
HUGE_BAD = {"seeds", "m_p", "l_p", "speed", "horizon_s", "sigma_mass", "sigma_inertia", "sigma_length", "points",
            "duration_s", "steps", "window_s", "start_s", "k_coup", "init_k_coup", "train_fraction"}
# Strings that name something from a registry (an unknown name must be refused).
NAMED = {"plant", "scenario", "controllers", "mode", "gradient", "integrator", "weighting", "cable", "payload",
         "batching", "acceleration", "base", "arm_joints", "payload_map", "attachment", "hook", "rotors",
         "arm_actuators", "mjcf"}


class Accepted(Exception):
    """A mutated input reached the compute: the mutation was not an error (a test domain to fix)."""


@pytest.fixture(autouse=True)
def tripwires(monkeypatch):
    def accepted(*a, **k):
        raise Accepted("a mutated input was accepted and reached the compute")

    monkeypatch.setattr(engine, "_run_chunks", accepted)
    monkeypatch.setattr(tuner, "compile_objective", accepted)
    monkeypatch.setattr(commands, "run_sysid", accepted)
    import mjx_quadarm.sweep.one_run as one_run

    monkeypatch.setattr(one_run, "make_rollout", accepted)


# ---------------------------------------------------------------------------------------------- TOML
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def dumps(doc: dict, prefix: str = "") -> str:
    """TOML text of ``doc`` (tables, arrays of tables, inline values): enough for the specs here."""
    lines, tables, arrays = [], [], []
    for k, v in doc.items():
        if isinstance(v, dict) and not (prefix.startswith("variants") or prefix == "variants"):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays.append((k, v))
        else:
            lines.append(f"{json.dumps(k)} = {_toml_value(v)}")
    text = "\n".join(lines) + "\n"
    for k, v in tables:
        name = f"{prefix}.{k}" if prefix else k
        text += f"\n[{name}]\n" + dumps(v, name)
    for k, v in arrays:
        name = f"{prefix}.{k}" if prefix else k
        for t in v:
            text += f"\n[[{name}]]\n" + dumps(t, name)
    return text


def leaves(doc, path=()):
    """``(path, value)`` of every entry (scalars, lists, tables) below the top level."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc)
    for k, v in items:
        p = path + (k,)
        yield p, v
        if isinstance(v, dict) or (isinstance(v, list) and v and isinstance(v[0], (dict, list))):
            yield from leaves(v, p)


def _set(doc, path, value):
    d = doc
    for k in path[:-1]:
        d = d[k]
    if value is _DELETE:
        del d[path[-1]]
    else:
        d[path[-1]] = value


_DELETE = object()


def _key(path) -> str:
    """The entry's name as a message names it (the last key, not a list position)."""
    for k in reversed(path):
        if isinstance(k, str):
            return k
    return str(path[0])


def _bad_values(path, v):
    """Values no spec may hold at ``path`` (its type's wrong values, then its field's)."""
    key = _key(path)
    if isinstance(v, bool):
        return ["yes", 2.5]
    if isinstance(v, (int, float)):
        out = [math.nan, math.inf, -math.inf, "abc", True, {"x": 1}]
        if v > 0 and key not in NEGATIVE_OK:
            out.append(-v if isinstance(v, int) else -abs(v) - 0.5)
        if key in HUGE_BAD:
            out.append(v * 10**9 if isinstance(v, int) else float(v) * 1e9 + 1e9)
        return out
    if isinstance(v, str):
        out = [42, {"x": 1}]
        if key in NAMED:
            out.append("zz_no_such_" + key)
        if key == "name" and path[0] == "experiment":
            out.append("")
        return out
    if isinstance(v, list):
        out = [[], "abc"]
        if v and isinstance(v[0], (int, float)) and not isinstance(v[0], bool):
            out.append([math.nan] * len(v))
        return out
    if isinstance(v, dict):
        return [3, "abc", [1, 2]]
    return []


@st.composite
def mutations(draw, base_names=tuple(BASES)):
    """``(base, how, description, spec text, files, the word the message must hold, out kind)``."""
    base = draw(st.sampled_from(base_names))
    cmd, text, files = BASES[base] if base in BASES else ("sysid", SYSID, {})
    doc = tomllib.loads(text)
    files = dict(files)
    how = draw(st.sampled_from(["value"] * 6 + ["unknown key", "malformed", "garbage", "out"]
                               + (["bad mjcf", "bad map"] if base == "mjcf" else [])))
    out_kind, word = "fresh", None
    if how == "value":
        entries = [(p, v) for p, v in leaves(doc) if _bad_values(p, v)]
        path, v = draw(st.sampled_from(entries))
        bad = draw(st.sampled_from(_bad_values(path, v)))
        _set(doc, path, bad)
        text, word = dumps(doc), _key(path)
        how = f"{'.'.join(map(str, path))} = {bad!r}"
    elif how == "unknown key":
        tables = [(p, v) for p, v in leaves(doc) if isinstance(v, dict) and p[0] != "variants"] + [((), doc)]
        path, _ = draw(st.sampled_from(tables))
        _set(doc, path + (UNKNOWN_KEY,), 1.0)
        text, word = dumps(doc), UNKNOWN_KEY
        how = f"{'.'.join(map(str, path + (UNKNOWN_KEY,)))} = 1.0"
    elif how == "malformed":
        lines = text.splitlines()
        i = draw(st.integers(0, len(lines)))
        text = "\n".join(lines[:i] + ['broken = "no end', *lines[i:]])
        word = "malformed TOML"
    elif how == "garbage":
        text = draw(st.binary(min_size=1, max_size=64)).decode("latin-1") + "\x00\x01\xff"
        word = "spec"
    elif how == "out":
        out_kind = draw(st.sampled_from(["file", "under a file", "unwritable"]))
        word = "out"
        how = f"--out {out_kind}"
    elif how == "bad mjcf":
        xml = (DATA / "user_vehicle.xml").read_text()
        cut = draw(st.integers(10, len(xml) - 10))
        files["user_vehicle.xml"] = xml[:cut] + "<<"
        word = "mjcf"
    elif how == "bad map":
        entries = [(p, v) for p, v in leaves(doc) if p[:2] == ("plant", "map")]
        path, v = draw(st.sampled_from(entries))
        _set(doc, path, ["zz_none", "zz_none2"] if isinstance(v, list) else "zz_no_such_part")
        text, word = dumps(doc), "map"
        how = f"{'.'.join(map(str, path))} names a part the model lacks"
    return cmd, how, text, files, word, out_kind


def _folder(text: str, files: dict) -> tuple[Path, Path]:
    d = Path(tempfile.mkdtemp(prefix="quadarm-bad-"))
    for name, src in files.items():
        (d / name).write_text(src.read_text() if isinstance(src, Path) else src)
    (d / "spec.toml").write_text(text, encoding="latin-1" if "\x00" in text else "utf-8")
    return d, d / "spec.toml"


def _out(d: Path, kind: str) -> Path:
    if kind == "file":
        (d / "a-file").write_text("")
        return d / "a-file"
    if kind == "under a file":
        (d / "a-file").write_text("")
        return d / "a-file" / "out"
    if kind == "unwritable":
        return Path("/proc/quadarm-no-such/out")  # not creatable, even by root
    return d / "out"


def _run(argv, how: str = "") -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = cli.main(argv)
        except SystemExit as e:  # argparse's own errors
            rc = e.code
        except Accepted:
            pytest.fail(f"accepted: {how}", pytrace=False)
    return rc, err.getvalue()


def _check(how, rc, err, word, out: Path, kind: str):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, f"{how}: exit {rc}\n{err[-2000:]}"
    assert len(lines) == 1 and lines[0].startswith("quadarm: error: "), f"{how}: {lines}"
    assert "Traceback" not in err
    assert word in lines[0], f"{how}: the line does not name {word!r}: {lines[0]}"
    if kind == "fresh":
        assert not out.exists() or not any(out.iterdir()), f"{how}: wrote {sorted(p.name for p in out.iterdir())}"


_SETTINGS = dict(derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                         HealthCheck.function_scoped_fixture])


@settings(max_examples=EXAMPLES["spec"], **_SETTINGS)
@given(mutations())
def test_a_mutated_sweep_or_tune_spec_is_one_line_and_exit_2(m):
    cmd, how, text, files, word, kind = m
    hypothesis.event(how.split(" = ")[0].split(".")[0] if " = " in how else how.split(":")[0][:20])
    d, spec = _folder(text, files)
    try:
        out = _out(d, kind)
        rc, err = _run([cmd, str(spec), "--out", str(out), "--no-progress"], f"{cmd}: {how}")
        _check(how, rc, err, word, out, kind)
    finally:
        shutil.rmtree(d, ignore_errors=True)


@settings(max_examples=EXAMPLES["sysid"], **_SETTINGS)
@given(mutations(base_names=("sysid",)))
def test_a_mutated_sysid_spec_is_one_line_and_exit_2(m):
    cmd, how, text, files, word, kind = m
    d, spec = _folder(text, files)
    try:
        out = _out(d, kind)
        rc, err = _run([cmd, str(spec), "--out", str(out)], f"{cmd}: {how}")
        _check(how, rc, err, word, out, kind)
    finally:
        shutil.rmtree(d, ignore_errors=True)


RUN_FLAGS = {  # flag: values it must refuse
    "--mass": ["nan", "inf", "-0.1", "0", "1e9", "abc"],
    "--length": ["nan", "-inf", "-1", "0", "1e9", "x"],
    "--speed": ["nan", "inf", "-1.5", "0", "1e9"],
    "--k-coup": ["nan", "-0.5", "1.5", "inf"],
    "--horizon": ["nan", "-1", "0", "1e9", "inf"],
    "--scenario": ["circle", "", "FIGURE8 "],
    "--controller": ["lqr", "", "mcg/coop"],
    "--mode": ["both", ""],
    "--plant": ["rope", "", "mjcf2"],
    "--estimator": ["kalman", ""],
    "--model": ["learned", "identified"],
    "--gains": ["MISSING"],
    "--sysid": ["MISSING"],
    "--rls-acceleration": ["jerk"],
    "--seed": ["-1", "1.5", "abc"],
    "--out": ["FILE", "FILE/under", "/proc/quadarm-no-such/out"],
}


@settings(max_examples=EXAMPLES["run"], **_SETTINGS)
@given(st.sampled_from(sorted(RUN_FLAGS)).flatmap(lambda f: st.tuples(st.just(f), st.sampled_from(RUN_FLAGS[f]))))
def test_a_bad_quadarm_run_flag_is_one_line_and_exit_2(fv):
    flag, value = fv
    d = Path(tempfile.mkdtemp(prefix="quadarm-bad-"))
    try:
        (d / "FILE").write_text("")
        args = {"--scenario": "step", "--controller": "mcg", "--mass": "0.24", "--length": "1.15",
                "--out": str(d / "out")}
        args[flag] = value.replace("FILE", str(d / "FILE")).replace("MISSING", str(d / "missing"))
        if flag == "--gains":
            args["--controller"] = "tuned"
        if flag == "--seed":
            args["--sysid"] = str(d / "missing")
        rc, err = _run(["run"] + [x for kv in args.items() for x in kv], f"run {flag} {value!r}")
        word = {"--k-coup": "k-coup", "--rls-acceleration": "rls-acceleration"}.get(flag, flag.lstrip("-"))
        if flag == "--seed":
            word = "seed" if "invalid int" in err else "sysid"
        _check(f"run {flag} {value!r}", rc, err, word, d / "out", "fresh" if flag != "--out" else "out")
    finally:
        shutil.rmtree(d, ignore_errors=True)


@settings(max_examples=EXAMPLES["api"], **_SETTINGS)
@given(mutations(base_names=("quick", "mjcf", "study")))
def test_the_python_api_raises_one_spec_error_naming_the_entry(m):
    """``mjx_quadarm.sweep`` (the Python API) raises ``SpecError`` (a ``ValueError``) naming the
    entry, before writing anything (``--out`` mutations: the folder given to the function)."""
    _, how, text, files, word, kind = m
    d, spec = _folder(text, files)
    try:
        out = _out(d, kind)
        with pytest.raises(SpecError) as e:
            mjx_quadarm.sweep(spec, out, progress=False)
        assert word in str(e.value) and "\n" not in str(e.value).strip(), f"{how}: {e.value}"
        if kind == "fresh":
            assert not out.exists() or not any(out.iterdir()), how
    finally:
        shutil.rmtree(d, ignore_errors=True)
