"""`load` and `Case`: the file as the CLI checks it, its resolved values."""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
import pandas as pd
import pytest

import eha_sweep

EHA_NODES = [
    "pump_inlet", "pump_outlet", "pump_leakage", "pump_shell",
    "accumulator", "accumulator_shell", "cylinder", "cylinder_shell",
]


def test_a_sweep_file_is_loaded_with_its_base_chain_resolved(hot_day, hot_day_csv):
    assert hot_day.name == "certification-hot-day"
    assert hot_day.network == "eha"
    assert hot_day.nodes == EHA_NODES
    p = hot_day.parameters
    assert p["T_a"] == 40.0  # mission-profile.toml's ground ambient
    assert 0.85 < p["eta_v"] < 0.97
    assert hot_day.limits == {"pump_outlet": 85.0, "cylinder": 80.0, "cylinder_shell": 75.0}
    assert hot_day.samples == 10000 and hot_day.seed == 2026 and hot_day.method == "lhs"
    # The inputs of variants.csv, in its order.
    inputs = list(hot_day_csv.columns[1 : 1 + len(hot_day.uncertain)])
    assert list(hot_day.uncertain) == inputs
    # The output columns of variants.csv, in its order.
    assert hot_day.output_columns == list(hot_day_csv.columns[1 + len(inputs) :])


def test_the_uncertain_inputs_are_dicts_in_the_files_syntax(hot_day):
    u = hot_day.uncertain
    k = hot_day.parameters["k_fwp"]
    # `relative` with pm = 0.3 is the uniform it stands for.
    assert u["k_fwp"] == {"dist": "uniform", "min": pytest.approx(0.7 * k), "max": pytest.approx(1.3 * k)}
    assert u["eta_v"] == {"dist": "truncnormal", "mean": 0.92, "std": 0.015, "min": 0.86, "max": 0.97}
    assert u["T_a"] == {"dist": "triangular", "min": 35.0, "mode": 40.0, "max": 45.0}


def test_the_correlation_is_the_copulas(hot_day):
    rank = hot_day.rank_correlation
    assert rank.loc["k_fwp", "k_fwc"] == 0.5 and rank.loc["k_fwc", "k_fwp"] == 0.5
    assert rank.loc["k_fwp", "k_wpa"] == 0.0
    r = hot_day.normal_correlation
    assert r.loc["k_fwp", "k_fwc"] == pytest.approx(2 * math.sin(math.pi * 0.5 / 6), abs=1e-15)
    assert np.allclose(np.diag(r.to_numpy()), 1.0)


def test_an_independent_study_has_no_rank_correlation(root):
    case = eha_sweep.load(root / "sweeps/sensitivity.toml")
    assert case.rank_correlation is None
    assert np.array_equal(case.normal_correlation.to_numpy(), np.eye(len(case.uncertain)))
    assert case.method == "saltelli"


def test_the_design_is_the_studys_own_draws_bit_for_bit(hot_day, hot_day_csv):
    d = hot_day.design()
    assert len(d) == 10000 and list(d.index[:3]) == [0, 1, 2]
    for name in hot_day.uncertain:
        # variants.csv prints each draw in the shortest form that reads back
        # to the same double: repr() of the design's value is that text.
        assert [repr(float(x)) for x in d[name]] == list(hot_day_csv[name]), name
    part = hot_day.design(100, 103)
    assert list(part.index) == [100, 101, 102]
    assert part.equals(d.iloc[100:103])


def test_quantiles_map_unit_points_through_each_marginal(hot_day):
    u = np.full((3, len(hot_day.uncertain)), 0.5)
    u[1, :] = 1e-9
    u[2, :] = 1 - 1e-9
    q = hot_day.quantiles(u)
    assert q.loc[0, "T_a"] == pytest.approx(40.0)  # the triangular's mode is its median here
    # The truncated normal's median: mean + std Phi^-1((Phi(a) + Phi(b)) / 2).
    n = NormalDist()
    a, b = n.cdf((0.86 - 0.92) / 0.015), n.cdf((0.97 - 0.92) / 0.015)
    assert q.loc[0, "eta_v"] == pytest.approx(0.92 + 0.015 * n.inv_cdf(0.5 * (a + b)), abs=1e-12)
    k = hot_day.uncertain["k_fwp"]
    assert q.loc[1, "k_fwp"] == pytest.approx(k["min"], rel=1e-6)
    assert q.loc[2, "k_fwp"] == pytest.approx(k["max"], rel=1e-6)
    with pytest.raises(eha_sweep.InputError) as e:
        hot_day.quantiles(np.full((2, len(hot_day.uncertain)), 1.5))
    assert e.value.key == "eta_v" and "(0, 1)" in e.value.message


def test_a_case_file_and_a_case_on_another_network_load(root):
    case = eha_sweep.load(root / "sweeps/paper-fig6.toml")
    assert case.uncertain == {} and case.limits == {}
    assert case.nodes == EHA_NODES
    conv = eha_sweep.load(root / "sweeps/conventional-pump.toml")
    assert conv.network == "conventional"
    assert conv.nodes == ["inlet", "outlet", "leakage", "shell"]
    out = conv.evaluate({"T_0": [20.0, 30.0]})
    assert list(out["status"]) == ["ok", "ok"]
    assert out["final_outlet_c"][1] > out["final_outlet_c"][0]


def test_a_network_file_alone_is_refused_saying_how_a_case_names_it(root):
    with pytest.raises(eha_sweep.InputError) as e:
        eha_sweep.load(root / "models/conventional.toml")
    assert e.value.key == "node"
    assert 'network = "conventional.toml"' in e.value.message


def test_a_missing_file_is_an_input_error_naming_it(tmp_path):
    with pytest.raises(eha_sweep.InputError) as e:
        eha_sweep.load(tmp_path / "nowhere.toml")
    assert "nowhere.toml" in e.value.file
    assert isinstance(e.value, ValueError)
