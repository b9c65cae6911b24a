"""Shared fixtures: the repository root and the committed studies."""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd
import pytest

import eha_sweep

ROOT = Path(__file__).resolve().parents[2]


def in_ci() -> bool:
    """CI=true: a missing adapter fails the GPU test rather than skipping it
    (as the Rust suite's GPU tests do)."""
    return os.environ.get("CI", "") not in ("", "0", "false")


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def hot_day():
    """The certification study, planned (10 000 draws checked)."""
    return eha_sweep.load(ROOT / "sweeps/certification-hot-day.toml")


@pytest.fixture(scope="session")
def hot_day_csv() -> pd.DataFrame:
    """The committed variants.csv of the certification study, every cell as
    the text the file holds."""
    return pd.read_csv(
        ROOT / "results/certification-hot-day/variants.csv", dtype=str, keep_default_na=False
    )


@pytest.fixture(scope="session")
def rare_case():
    return eha_sweep.load(ROOT / "sweeps/rare-hot-day.toml")
