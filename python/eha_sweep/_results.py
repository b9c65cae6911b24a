"""A results folder as DataFrames, and a study run as the CLI runs it."""

from __future__ import annotations

import builtins
import json
import os
from pathlib import Path
from typing import Optional, Union

import pandas as pd

from . import _native
from ._errors import InputError

__all__ = ["Results", "open", "run"]

# The tables a results folder may hold (README.md, "What a run writes"), by
# the name of their attribute.
TABLES = {
    "variants": "variants.csv",
    "summary": "summary.csv",
    "exceedance": "exceedance.csv",
    "sensitivity": "sensitivity.csv",
    "bands": "bands.csv",
    "sensitivity_time": "sensitivity_time.csv",
    "rare_events": "rare_events.csv",
    "rare_levels": "rare_levels.csv",
    "rare_design_points": "rare_design_points.csv",
    "compare": "compare.csv",
    "timeseries": "timeseries.csv",
    "conventional_timeseries": "conventional_timeseries.csv",
    "steady_state": "steady_state.csv",
}


# Floats read back to the bit: pandas before 3 needs the round-trip parser
# for that (pandas 3 parses exactly by default and deprecates the option).
_EXACT = {"float_precision": "round_trip"} if int(pd.__version__.split(".")[0]) < 3 else {}


def run(
    path: Union[str, os.PathLike],
    out: Union[str, os.PathLike, None] = None,
    samples: Optional[int] = None,
    seed: Optional[int] = None,
    backend: str = "auto",
    force: bool = False,
    quiet: bool = True,
) -> "Results":
    """Run the study of a sweep file as ``eha-sweep run`` does, writing the
    same folder (``out``, by default ``results/<name>``), and open it.

    ``samples`` and ``seed`` override the file's as ``--samples`` and
    ``--seed`` do; ``backend`` is ``"auto"``, ``"cpu"`` or ``"gpu"``;
    ``force`` replaces an existing folder; ``quiet`` leaves out the progress
    bar (the table of results is printed either way). The GIL is released
    while the study runs.

    Raises :class:`InputError` for what the CLI refuses with exit status 2,
    ``RuntimeError`` for a run that failed (exit status 1).
    """
    path = os.fspath(path)
    argv = ["eha-sweep", "run", path, "--backend", _choice(backend)]
    for flag, v in (("--samples", samples), ("--seed", seed)):
        if v is not None:
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise InputError("command line", flag, f"{v!r}: must be a whole number >= 0")
            argv += [flag, str(v)]
    if out is None:
        out = _native.default_out(path)
    argv += ["--out", os.fspath(out)]
    if force:
        argv.append("--force")
    if quiet:
        argv.append("--quiet")
    _native.run_cli(argv)
    return Results(out)


def _choice(backend: str) -> str:
    if backend not in ("auto", "cpu", "gpu"):
        raise InputError("command line", "--backend", f"{backend!r}: must be \"auto\", \"cpu\" or \"gpu\"")
    return backend


def open(folder: Union[str, os.PathLike]) -> "Results":
    """A results folder (of ``run``, ``merge``, ``simulate``, ``compare`` or
    a rare-event study) as :class:`Results`."""
    return Results(folder)


class Results:
    """The tables of one results folder as DataFrames, read on first use.

    ``variants``, ``summary``, ``exceedance``, ``sensitivity``, ``bands``,
    and where the folder has them ``sensitivity_time``, ``rare_events``,
    ``rare_levels``, ``rare_design_points``, ``compare``, ``timeseries``,
    ``conventional_timeseries``, ``steady_state``; ``manifest`` as a dict.
    A table the folder does not have raises :class:`InputError` naming it;
    ``tables`` lists those it has. Numbers read back to the bit
    (``float_precision="round_trip"``).
    """

    def __init__(self, folder: Union[str, os.PathLike]):
        self.folder = Path(folder)
        manifest = self.folder / "manifest.json"
        if not self.folder.is_dir():
            raise InputError(str(self.folder), "", "no such results folder")
        if not manifest.is_file():
            raise InputError(
                str(self.folder), "manifest.json", "missing: not a results folder of eha-sweep (every job writes one)"
            )
        self._cache = {}

    def __repr__(self) -> str:
        return f"<eha_sweep.Results {str(self.folder)!r}: {', '.join(self.tables)}>"

    @property
    def manifest(self) -> dict:
        """``manifest.json``: the tool version, the study's inputs and
        resolved case, the model, the step, the run's backend and timing."""
        if "manifest" not in self._cache:
            with builtins.open(self.folder / "manifest.json", encoding="utf-8") as f:
                self._cache["manifest"] = json.load(f)
        return self._cache["manifest"]

    @property
    def tables(self) -> list:
        """The names of the tables this folder has."""
        return [name for name, file in TABLES.items() if (self.folder / file).is_file()]

    def table(self, name: str) -> pd.DataFrame:
        """The table ``name`` (an attribute name, or its file name)."""
        file = TABLES.get(name, name)
        if file not in TABLES.values():
            raise InputError(str(self.folder), name, f"not a table of eha-sweep; one of {', '.join(TABLES)}")
        if file not in self._cache:
            path = self.folder / file
            if not path.is_file():
                has = ", ".join(self.tables) or "none"
                raise InputError(str(self.folder), file, f"this folder has no {file} (its tables: {has})")
            self._cache[file] = pd.read_csv(path, keep_default_na=False, na_values=[""], **_EXACT)
        return self._cache[file]

    variants = property(lambda self: self.table("variants"), doc="variants.csv: a row per variant")
    summary = property(lambda self: self.table("summary"), doc="summary.csv: statistics of the peaks")
    exceedance = property(lambda self: self.table("exceedance"), doc="exceedance.csv: per limit")
    sensitivity = property(lambda self: self.table("sensitivity"), doc="sensitivity.csv: per parameter and node")
    bands = property(lambda self: self.table("bands"), doc="bands.csv: p5 / p50 / p95 over time")
    sensitivity_time = property(lambda self: self.table("sensitivity_time"), doc="sensitivity_time.csv")
    rare_events = property(lambda self: self.table("rare_events"), doc="rare_events.csv: per limit and method")
    rare_levels = property(lambda self: self.table("rare_levels"), doc="rare_levels.csv: subset levels")
    rare_design_points = property(lambda self: self.table("rare_design_points"), doc="rare_design_points.csv")
    compare = property(lambda self: self.table("compare"), doc="compare.csv: paired differences")
    timeseries = property(lambda self: self.table("timeseries"), doc="timeseries.csv (simulate)")
    conventional_timeseries = property(lambda self: self.table("conventional_timeseries"))
    steady_state = property(lambda self: self.table("steady_state"), doc="steady_state.csv (simulate)")
