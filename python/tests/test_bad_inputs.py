"""Every bad input the CLI refuses is an InputError naming the same key.

The fixtures are the project's own tables of bad inputs, read out of the
Rust suite so that they cannot drift apart: `bad_inputs_table` in
tests/integration/reliability.rs (the entries `simulate` and plain `run`
refuse; those that need a flag are the flags' business) and the
`assert_bad_sweep` edits of tests/integration/sweep_cli.rs. Each becomes a
file in a scratch folder; `eha_sweep.load` must raise InputError with the
needle the Rust test expects, and its line must be the CLI's own: the line
`eha-sweep` prints (the binary where it is built, else the CLI's code run
in-process through `eha_sweep.run`).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import pytest

import eha_sweep

from conftest import ROOT

STRING = r'"(?:[^"\\]|\\.)*"'


def rust_str(lit: str) -> str:
    """A Rust string literal's value (the escapes these tables use)."""
    return json.loads(lit.replace("\\'", "'"))


def bad_inputs_table():
    """(what, file text, command, needle) of reliability.rs's table."""
    src = (ROOT / "tests/integration/reliability.rs").read_text()
    body = src[src.index("fn bad_inputs_table()") :]
    body = body[: body.index("for (what, text, cmd, code, needle) in cases")]
    reference = (ROOT / "sweeps/paper-fig6.toml").read_text()
    base = str(ROOT / "sweeps/paper-fig6.toml")
    out = []
    entry = re.compile(rf"^\s*\(({STRING}),\s*(.*),\s*vec!\[(.*?)\],\s*(\d+),\s*({STRING})\),\s*$")
    for line in body.splitlines():
        m = entry.match(line)
        if not m:
            continue
        what, expr, cmd, code, needle = m.groups()
        cmd = [rust_str(c) for c in re.findall(STRING, cmd)]
        if cmd not in ([], ["run"]) or code != "2":
            continue
        out.append((rust_str(what), text_of(expr, reference, base), cmd, rust_str(needle)))
    return out


def text_of(expr: str, reference: str, base: str) -> str:
    """The file text a table entry's Rust expression builds."""
    expr = expr.strip()
    m = re.fullmatch(rf"with_abs_base\(({STRING})\)", expr)
    if m:
        return f"base = {json.dumps(base)}\n{rust_str(m.group(1))}\n"
    m = re.fullmatch(rf"({STRING})\.to_string\(\)", expr)
    if m:
        return rust_str(m.group(1))
    assert expr.startswith("reference"), expr
    text, rest = reference, expr[len("reference") :]
    for m in re.finditer(rf"\.replace\(({STRING}),\s*({STRING})\)|\.clone\(\)", rest):
        if m.group(1):
            text = text.replace(rust_str(m.group(1)), rust_str(m.group(2)))
    return text


def bad_sweep_edits():
    """(needle, text) of sweep_cli.rs's single-replace `assert_bad_sweep` calls."""
    src = (ROOT / "tests/integration/sweep_cli.rs").read_text()
    small = (ROOT / "tests/fixtures/small-sweep.toml").read_text()
    small = small.replace(
        'base = "../../sweeps/paper-fig6.toml"', f"base = {json.dumps(str(ROOT / 'sweeps/paper-fig6.toml'))}"
    )
    call = re.compile(
        rf"assert_bad_sweep\(\s*\|t\|\s*\{{?\s*t\.replace\(\s*({STRING}),\s*({STRING}),?\s*\)\s*\}}?,\s*({STRING}),?\s*\);",
        re.S,
    )
    return [(rust_str(n), small.replace(rust_str(a), rust_str(b))) for a, b, n in call.findall(src)]


TABLE = bad_inputs_table()
EDITS = bad_sweep_edits()
CASES = [(w, t, c, n) for w, t, c, n in TABLE] + [(f"sweep edit: {n}", t, ["run"], n) for n, t in EDITS]


def test_the_fixture_tables_were_read():
    # If the Rust tables change shape this parser must follow; it fails here
    # rather than testing nothing.
    assert len(TABLE) >= 20, [w for w, *_ in TABLE]
    assert len(EDITS) >= 8, [n for n, _ in EDITS]


def binary():
    exe = os.environ.get("EHA_SWEEP_BIN") or str(ROOT / "target/release/eha-sweep")
    return exe if os.path.isfile(exe) and os.access(exe, os.X_OK) else None


def cli_line(tmp: Path, cmd: list) -> str:
    """The error line the CLI prints for case.toml in `tmp`."""
    args = ["run", "case.toml", "--out", "out", "-q"] if cmd == ["run"] else ["simulate", "case.toml", "--out", "out"]
    exe = binary()
    if exe:
        p = subprocess.run([exe, *args], cwd=tmp, capture_output=True, text=True, timeout=300)
        assert p.returncode == 2, p.stderr
        lines = [l for l in p.stderr.splitlines() if l.startswith("error: ")]
        assert len(lines) == 1, p.stderr
        return lines[0][len("error: ") :]
    if cmd == ["run"]:
        with pytest.raises(eha_sweep.InputError) as e:
            eha_sweep.run("case.toml", out="out")
        return str(e.value)
    return None  # `simulate` has no in-process entry; the needle still holds


@pytest.mark.parametrize("what, text, cmd, needle", CASES, ids=[c[0] for c in CASES])
def test_a_refused_input_is_an_input_error_naming_the_same_key(tmp_path, monkeypatch, what, text, cmd, needle):
    (tmp_path / "case.toml").write_text(text)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(eha_sweep.InputError) as e:
        eha_sweep.load("case.toml")
    err = e.value
    assert isinstance(err, ValueError)
    assert needle in str(err), f"{what}: expected {needle!r} in {err}"
    assert "panicked" not in str(err)
    line = cli_line(tmp_path, cmd)
    if line is not None:
        assert str(err) == line, what
    assert not (tmp_path / "out").exists()
    # Where the needle is a key path, it is the error's key.
    bare = needle.strip("`")
    if re.fullmatch(r"[A-Za-z_]+(\.[A-Za-z_0-9]+|\[\d+\])+", bare) and not bare.endswith(".toml"):
        assert bare in err.key, f"{what}: key {err.key!r}, the CLI's test names {bare!r}"
