"""`Case.evaluate`: the committed study reproduced, failures as rows, bad
input as InputError."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import eha_sweep

from conftest import in_ci


def numeric_outputs(case):
    return [c for c in case.output_columns if c != "status"]


def cells(values: pd.Series, decimals: int) -> list:
    """The cells variants.csv prints for `values`: fixed decimals, empty for NaN."""
    return ["" if np.isnan(x) else f"{x:.{decimals}f}" for x in values]


def mismatches(case, out: pd.DataFrame, csv: pd.DataFrame) -> dict:
    """Per output column, the rows whose printed cell differs from the file's."""
    bad = {}
    for col in numeric_outputs(case):
        mine = cells(out[col], case.decimals[col])
        theirs = list(csv[col])
        rows = [i for i, (a, b) in enumerate(zip(mine, theirs)) if a != b]
        if rows:
            bad[col] = rows
    if list(out["status"]) != list(csv["status"]):
        bad["status"] = [i for i, (a, b) in enumerate(zip(out["status"], csv["status"])) if a != b]
    return bad


@pytest.fixture(scope="module")
def cpu_out(hot_day):
    """The 10 000 committed variants, their exact draws, on the CPU."""
    return hot_day.evaluate(hot_day.design(), backend="cpu")


def test_the_committed_study_is_reproduced_cell_for_cell_on_the_cpu(hot_day, hot_day_csv, cpu_out):
    assert len(cpu_out) == 10000
    assert list(cpu_out.columns) == hot_day.output_columns
    assert mismatches(hot_day, cpu_out, hot_day_csv) == {}
    # Unrounded: the values carry more than the printed decimals.
    peak = cpu_out["peak_pump_outlet_c"]
    assert (peak != peak.round(4)).mean() > 0.99


def test_the_printed_inputs_give_the_same_cells(hot_day, hot_day_csv, cpu_out):
    # The inputs as printed in variants.csv, read back as numbers: the file
    # prints each draw in the shortest form that reads back to the same
    # double, so these are the study's exact inputs and the outputs agree to
    # the bit, not only to the printed decimals.
    printed = hot_day_csv[list(hot_day.uncertain)].astype(np.float64)
    out = hot_day.evaluate(printed.iloc[:2000])
    for col in numeric_outputs(hot_day):
        diff = np.nanmax(np.abs(out[col].to_numpy() - cpu_out[col].to_numpy()[:2000]))
        assert diff == 0.0, col


def test_a_dict_and_a_dataframe_give_the_same_rows_and_the_index_is_kept(hot_day):
    df = hot_day.design(0, 4)
    a = hot_day.evaluate(df)
    assert list(a.index) == [0, 1, 2, 3]
    b = hot_day.evaluate({k: df[k].to_numpy() for k in df.columns})
    assert list(b.index) == [0, 1, 2, 3]
    pd.testing.assert_frame_equal(a.reset_index(drop=True), b)
    shifted = df.set_index(pd.Index([10, 11, 12, 13]))
    assert list(hot_day.evaluate(shifted).index) == [10, 11, 12, 13]
    # Rows are independent: a row alone gives the numbers it gives in a batch.
    one = hot_day.evaluate(df.iloc[2:3])
    pd.testing.assert_frame_equal(one, a.iloc[2:3])


def test_threads_give_the_same_numbers(hot_day):
    df = hot_day.design(0, 40)
    pd.testing.assert_frame_equal(hot_day.evaluate(df, threads=1), hot_day.evaluate(df))


def test_any_declared_parameter_is_an_input(hot_day):
    # The pump's nominal speed is not uncertain in the study.
    omega = hot_day.parameters["omega"]
    out = hot_day.evaluate({"omega": [0.8 * omega, omega]})
    assert list(out["status"]) == ["ok", "ok"]
    assert out["peak_pump_outlet_c"][0] < out["peak_pump_outlet_c"][1] - 1.0
    nominal = hot_day.evaluate({"T_a": [hot_day.parameters["T_a"]]})
    assert nominal["peak_pump_outlet_c"][0] == out["peak_pump_outlet_c"][1]


def test_a_row_that_cannot_run_is_a_failed_row_never_an_exception(hot_day):
    out = hot_day.evaluate({"eta_v": [0.92, 1.4, np.nan, 0.9]})
    s = list(out["status"])
    assert s[0] == "ok" and s[3] == "ok"
    assert s[1].startswith("failed: invalid input: `eta_v` = 1.4: must be"), s[1]
    assert s[2] == "failed: invalid input: `eta_v` = NaN: must be a finite number", s[2]
    assert out.loc[[1, 2], numeric_outputs(hot_day)].isna().all().all()
    assert out.loc[[0, 3], "peak_pump_outlet_c"].notna().all()


def test_no_rows_is_an_empty_table(hot_day):
    out = hot_day.evaluate({"T_a": np.array([], dtype=float)})
    assert len(out) == 0 and list(out.columns) == hot_day.output_columns


@pytest.mark.parametrize(
    "inputs, key, needle",
    [
        ({"eta_w": [0.9]}, "eta_w", "did you mean `eta_v`"),
        ({"eta_v": [0.9, 0.91], "T_a": [40.0]}, "T_a", "1 values, but `eta_v` has 2"),
        ({"T_nu1": [40.0]}, "T_nu1", "does not set it"),
        ({"eta_v": [[0.9, 0.91]]}, "eta_v", "every input must be 1-D"),
        ({"eta_v": ["high"]}, "eta_v", "not numbers"),
        ([0.9, 0.91], "", "give a DataFrame or a dict"),
    ],
)
def test_bad_inputs_raise_input_error_naming_the_key(hot_day, inputs, key, needle):
    with pytest.raises(eha_sweep.InputError) as e:
        hot_day.evaluate(inputs)
    assert e.value.file == "inputs"
    assert e.value.key == key
    assert needle in str(e.value)


def test_a_bad_backend_or_thread_count_is_an_input_error(hot_day):
    with pytest.raises(eha_sweep.InputError) as e:
        hot_day.evaluate({"T_a": [40.0]}, backend="tpu")
    assert e.value.key == "backend"
    with pytest.raises(eha_sweep.InputError) as e:
        hot_day.evaluate({"T_a": [40.0]}, threads=0)
    assert e.value.key == "threads"


def test_the_gil_is_released_while_a_batch_runs(hot_day):
    import threading
    import time

    df = hot_day.design(0, 2000)
    ticks = []
    done = threading.Event()

    def tick():
        while not done.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.005)

    t = threading.Thread(target=tick)
    t.start()
    start = time.perf_counter()
    hot_day.evaluate(df, threads=1)
    end = time.perf_counter()
    done.set()
    t.join()
    during = [x for x in ticks if start < x < end]
    # With the GIL held the thread could not run at all during the batch
    # (one worker thread, so that a core is free for it).
    assert end - start > 0.1
    assert len(during) >= 5, (len(during), end - start)


def test_the_gpu_backend_agrees_within_0_05_k(hot_day, hot_day_csv, cpu_out):
    rows = hot_day.design(0, 512)
    try:
        gpu = hot_day.evaluate(rows, backend="gpu")
    except RuntimeError as e:
        if in_ci():
            raise
        pytest.skip(f"no GPU adapter: {e}")
    cpu = cpu_out.iloc[:512]
    assert list(gpu["status"]) == list(cpu["status"])
    temps = [c for c in numeric_outputs(hot_day) if c.endswith("_c")]
    worst = max(float(np.nanmax(np.abs(gpu[c].to_numpy() - cpu[c].to_numpy()))) for c in temps)
    assert worst < 0.05, worst
