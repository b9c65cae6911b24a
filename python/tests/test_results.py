"""`run` and `open`: the CLI's folder, its tables as DataFrames."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import eha_sweep


def test_open_reads_every_table_of_a_committed_folder(root):
    res = eha_sweep.open(root / "results/certification-hot-day")
    assert {"variants", "summary", "exceedance", "sensitivity", "bands"} <= set(res.tables)
    v = res.variants
    assert len(v) == 10000 and v["status"].eq("ok").all()
    # Numbers read back to the bit: the inputs are the shortest round-trip text.
    text = pd.read_csv(root / "results/certification-hot-day/variants.csv", dtype=str)
    assert [repr(x) for x in v["eta_v"][:50]] == list(text["eta_v"][:50])
    assert res.summary.set_index("node").loc["pump_outlet", "max"] == pytest.approx(v["peak_pump_outlet_c"].max())
    ex = res.exceedance.set_index("node")
    assert ex.loc["pump_outlet", "exceed_count"] == (v["peak_pump_outlet_c"] > 85.0).sum()
    assert res.manifest["samples"] == 10000 and res.manifest["seed"] == 2026
    assert "time_s" in res.bands.columns


def test_open_reads_rare_event_and_time_resolved_tables(root):
    rare = eha_sweep.open(root / "results/rare-hot-day")
    ev = rare.rare_events.set_index("method")
    assert ev.loc["form", "beta"] == 4.9166
    assert "variants" not in rare.tables
    with pytest.raises(eha_sweep.InputError) as e:
        rare.variants
    assert e.value.key == "variants.csv" and "rare_events" in e.value.message
    sens = eha_sweep.open(root / "results/sensitivity")
    assert {"sensitivity_time", "sensitivity"} <= set(sens.tables)
    assert set(sens.sensitivity_time["node"]) >= {"pump_outlet"}


def test_open_refuses_what_is_not_a_results_folder(root, tmp_path):
    with pytest.raises(eha_sweep.InputError) as e:
        eha_sweep.open(tmp_path / "missing")
    assert "no such results folder" in str(e.value)
    with pytest.raises(eha_sweep.InputError) as e:
        eha_sweep.open(root / "sweeps")
    assert e.value.key == "manifest.json"


def test_run_writes_the_folder_the_cli_writes(root, tmp_path):
    sweep = root / "tests/fixtures/small-sweep.toml"
    res = eha_sweep.run(sweep, out=tmp_path / "a", samples=16, seed=5, backend="cpu")
    assert len(res.variants) == 16 and res.manifest["seed"] == 5 and res.manifest["samples"] == 16
    assert (tmp_path / "a" / "report.html").is_file()
    # The same study through evaluate: the rows of its variants.csv.
    case = eha_sweep.load(sweep)
    # (load takes the file's samples and seed; the design of run's flags is
    # not this one, so compare through the folder's own inputs.)
    inputs = res.variants[list(case.uncertain)]
    out = case.evaluate(inputs)
    for col in ("peak_pump_outlet_c", "final_cylinder_shell_c"):
        printed = [f"{x:.4f}" for x in out[col]]
        assert printed == [f"{x:.4f}" for x in res.variants[col]], col
    # A folder that exists needs force, as on the command line (exit 2).
    with pytest.raises(eha_sweep.InputError) as e:
        eha_sweep.run(sweep, out=tmp_path / "a", samples=16, seed=5, backend="cpu")
    assert "force" in str(e.value)
    again = eha_sweep.run(sweep, out=tmp_path / "a", samples=16, seed=5, backend="cpu", force=True)
    pd.testing.assert_frame_equal(again.variants, res.variants)


def test_run_flags_are_checked_as_the_clis(root, tmp_path):
    sweep = root / "tests/fixtures/small-sweep.toml"
    with pytest.raises(eha_sweep.InputError) as e:
        eha_sweep.run(sweep, out=tmp_path / "b", samples=0)
    assert e.value.key == "--samples"
    with pytest.raises(eha_sweep.InputError) as e:
        eha_sweep.run(sweep, out=tmp_path / "b", samples=-1)
    assert e.value.key == "--samples"
    with pytest.raises(eha_sweep.InputError) as e:
        eha_sweep.run(sweep, out=tmp_path / "b", backend="fast")
    assert e.value.key == "--backend"
    assert not (tmp_path / "b").exists()


def test_the_plotting_example_draws_the_bands(root, tmp_path):
    import runpy

    mod = runpy.run_path(str(root / "python/examples/plot_bands.py"))
    out = mod["plot"](root / "results/certification-hot-day", tmp_path / "bands.png")
    assert out.stat().st_size > 20_000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_readme_example_runs(root, monkeypatch):
    readme = (root / "README.md").read_text()
    section = readme[readme.index("## Python") :]
    block = section[section.index("```python") + len("```python") : section.index("```", section.index("```python") + 9)]
    assert len(block.strip().splitlines()) == 5
    monkeypatch.chdir(root)
    scope = {}
    exec(compile(block, "README.md", "exec"), scope)
    assert len(scope["out"]) == 10000 and (scope["out"]["status"] == "ok").all()
    assert list(scope["hot"]["status"]) == ["ok", "ok"]
    assert scope["hot"]["peak_pump_outlet_c"].notna().all()
    assert len(scope["res"].variants) == 10000


def test_open_reads_compare_and_simulate_folders(root):
    cmp = eha_sweep.open(root / "results/oil-law-vs-constant")
    assert cmp.tables == ["compare"]
    assert "pump_outlet" in set(cmp.compare["node"])
    sim = eha_sweep.open(root / "results/paper-fig6")
    assert set(sim.tables) == {"timeseries", "conventional_timeseries", "steady_state"}
    ts = sim.timeseries
    assert ts.columns[0] == "time_s" and "pump_outlet_c" in ts.columns
    assert ts["time_s"].is_monotonic_increasing
