"""The Python UQ tools through the package: OpenTURNS' FORM and subset
simulation on the rare-hot-day limit state (the adapter), SALib's Sobol
study (evaluate), against the project's committed results."""

from __future__ import annotations

import runpy

import numpy as np
import pytest

import eha_sweep

ot = pytest.importorskip("openturns")


@pytest.fixture(scope="module")
def ot_example(root):
    return runpy.run_path(str(root / "python/examples/openturns_rare_hot_day.py"))


@pytest.fixture(scope="module")
def committed(root):
    return eha_sweep.open(root / "results/rare-hot-day").rare_events.set_index("method")


def test_the_distribution_is_the_cases_input_model(rare_case):
    import eha_sweep.openturns as eot

    d = eot.distribution(rare_case)
    assert list(d.getDescription()) == list(rare_case.uncertain)
    # Each marginal's quantiles are the case's (its own quantile function).
    u = np.array([[0.01] * 9, [0.5] * 9, [0.99] * 9])
    mine = rare_case.quantiles(u)
    for j, name in enumerate(rare_case.uncertain):
        m = d.getMarginal(j)
        for i in range(3):
            assert m.computeQuantile(u[i, j])[0] == pytest.approx(mine.iloc[i, j], rel=1e-10), name
    # The copula is the study's Gaussian copula of normal scores.
    r = rare_case.normal_correlation.to_numpy()
    c = d.getCopula()
    assert c.getImplementation().getClassName() == "NormalCopula"
    assert np.allclose(np.array(c.getShapeMatrix()), r, atol=1e-14)
    # ... whose rank correlation is the file's [[correlation]] rank = 0.5.
    names = list(rare_case.uncertain)
    i, j = names.index("k_fwp"), names.index("k_fwc")
    assert np.array(c.getSpearmanCorrelation())[i, j] == pytest.approx(0.5, abs=1e-9)


def test_the_function_is_evaluate_vectorised(rare_case):
    import eha_sweep.openturns as eot

    f = eot.function(rare_case, ["T_a", "eta_hm"], ["peak_pump_outlet_c", "final_cylinder_c"])
    x = ot.Sample([[40.0, 0.90], [44.0, 0.86]])
    y = np.array(f(x))
    out = rare_case.evaluate({"T_a": [40.0, 44.0], "eta_hm": [0.90, 0.86]})
    assert np.array_equal(y, out[["peak_pump_outlet_c", "final_cylinder_c"]].to_numpy())
    assert f([40.0, 0.90])[0] == y[0, 0]
    with pytest.raises(eha_sweep.InputError) as e:
        eot.function(rare_case, ["T_a"], "peak_pump_outlt_c")
    assert e.value.key == "peak_pump_outlt_c"


def test_form_through_the_adapter_gives_the_committed_beta(rare_case, ot_example, committed):
    beta, p, x, runs = ot_example["form"](rare_case)
    want = committed.loc["form", "beta"]
    assert want == 4.9166
    assert abs(beta - want) < 0.01, (beta, runs)


def test_subset_simulation_through_the_adapter_is_inside_the_committed_interval(rare_case, ot_example, committed):
    mean, ps, runs = ot_example["subset"](rare_case, repeats=4, per_level=2000, seed=0)
    lo, hi = committed.loc["subset", "ci_lo"], committed.loc["subset", "ci_hi"]
    assert lo <= mean <= hi, (mean, ps, lo, hi)


def test_salib_ranks_the_committed_top_three_for_the_pump_outlet(root):
    pytest.importorskip("SALib")
    mod = runpy.run_path(str(root / "python/examples/salib_sobol.py"))
    case = eha_sweep.load(root / "sweeps/sensitivity.toml")
    table = mod["sobol_indices"](case, "pump_outlet", n=256)
    ref = eha_sweep.open(root / "results/sensitivity").sensitivity
    ref = ref[ref["node"] == "pump_outlet"].sort_values("sobol_total", ascending=False)
    assert list(table.index[:3]) == list(ref["parameter"][:3]), (table, ref)
