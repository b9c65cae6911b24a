"""eha-sweep from Python: the engine as a batch model, results as DataFrames.

>>> import eha_sweep
>>> case = eha_sweep.load("sweeps/certification-hot-day.toml")
>>> out = case.evaluate({"T_a": [35.0, 45.0], "eta_v": [0.92, 0.90]})
>>> out["peak_pump_outlet_c"]
>>> res = eha_sweep.open("results/certification-hot-day"); res.summary

- :func:`load` reads and checks a case or sweep file exactly as
  ``eha-sweep run`` does and returns a :class:`Case`;
  :meth:`Case.evaluate` integrates any batch of parameter sets of it on the
  CPU or GPU backend (one row per input row, the output columns of
  ``variants.csv``, unrounded).
- :func:`run` runs a study as ``eha-sweep run`` does (the same folder);
  :func:`open` reads a results folder as :class:`Results` (DataFrames).
- :mod:`eha_sweep.openturns` (with OpenTURNS installed): a case as an
  ``ot.Function`` and its input model as an ``ot.Distribution``.
- :class:`InputError` (a ``ValueError``): bad input, with the file, the key
  and the message the CLI prints. A variant that fails is a row whose
  ``status`` says why, never an exception.
"""

from __future__ import annotations

from ._errors import InputError
from ._case import Case, load
from ._results import Results, open, run
from . import _native

__version__ = _native.__version__

__all__ = ["Case", "InputError", "Results", "load", "open", "run", "openturns"]


def __getattr__(name: str):
    # `eha_sweep.openturns` is imported on first use, so that the package
    # works without OpenTURNS installed.
    if name == "openturns":
        import importlib

        return importlib.import_module(".openturns", __name__)
    raise AttributeError(f"module 'eha_sweep' has no attribute {name!r}")
