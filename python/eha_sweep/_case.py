"""A checked case and its batch evaluation."""

from __future__ import annotations

import json
import os
from typing import Mapping, Optional, Union

import numpy as np
import pandas as pd

from . import _native
from ._errors import InputError

__all__ = ["Case", "load"]

BACKENDS = ("cpu", "gpu", "auto")


def load(path: Union[str, os.PathLike]) -> "Case":
    """Read, check and plan a case or sweep file as ``eha-sweep run`` does
    (the ``base`` chain, the network, every parameter, distribution,
    correlation and limit, every draw of the design, the step). A network
    file alone has no horizon or schedule: load a case that names it
    (``network = "my-actuator.toml"``).

    Raises :class:`InputError` naming the file, the key and the problem.
    """
    return Case(_native.load(os.fspath(path)))


class Case:
    """A case or sweep, checked and planned: its network, its resolved
    parameters, its input model, its limits and its integration step.

    Made by :func:`load`. Every variant :meth:`evaluate` integrates runs on
    the same schedule, horizon, step (``dt_s``, the study's automatic or
    given step), band samples and limits as the study's own variants.
    """

    def __init__(self, native):
        self._native = native

    def __repr__(self) -> str:
        return (
            f"<eha_sweep.Case {self.name!r} ({self.file}): network {self.network!r}, "
            f"{len(self.nodes)} nodes, {len(self.uncertain)} uncertain, dt {self.dt_s} s>"
        )

    @property
    def name(self) -> str:
        """The study's name (it names the default results folder)."""
        return self._native.name

    @property
    def file(self) -> str:
        """The file it was read from, as given."""
        return self._native.file

    @property
    def network(self) -> str:
        """The network's name (``eha``, ``conventional``, ... or a file's)."""
        return self._native.network

    @property
    def nodes(self) -> list:
        """The node ids, in the network's order (they name the output columns)."""
        return list(self._native.nodes)

    @property
    def parameters(self) -> dict:
        """Every parameter the case sets, resolved (``base`` chain, fluid
        preset, expressions), in file units (SI, temperatures in C)."""
        return dict(self._native.parameters)

    @property
    def uncertain(self) -> dict:
        """The declared distributions, by parameter, as dicts in the sweep
        file's syntax (``{"dist": "truncnormal", "mean": ..., ...}``; a
        ``relative`` range as the ``uniform`` it stands for)."""
        return {k: json.loads(v) for k, v in self._native.uncertain}

    @property
    def rank_correlation(self) -> Optional[pd.DataFrame]:
        """The Spearman rank correlation of the uncertain parameters
        (``[[correlation]]``), or None where they are independent."""
        m = self._native.rank_correlation
        if m is None:
            return None
        names = list(self.uncertain)
        return pd.DataFrame(np.array(m), index=names, columns=names)

    @property
    def normal_correlation(self) -> pd.DataFrame:
        """The Gaussian copula's correlation of normal scores,
        ``R = 2 sin(pi rho_s / 6)`` (the identity where independent): the
        input model the sweep, the rare-event study and the Shapley
        permutations sample."""
        names = list(self.uncertain)
        return pd.DataFrame(np.array(self._native.normal_correlation, dtype=float).reshape(len(names), len(names)),
                            index=names, columns=names)

    @property
    def limits(self) -> dict:
        """The temperature limits (C), by node."""
        return dict(self._native.limits)

    @property
    def dt_s(self) -> float:
        """The integration step (s) of every variant."""
        return self._native.dt_s

    @property
    def t_end_s(self) -> float:
        return self._native.t_end_s

    @property
    def samples(self) -> int:
        return self._native.samples

    @property
    def seed(self) -> int:
        return self._native.seed

    @property
    def method(self) -> str:
        return self._native.method

    @property
    def output_columns(self) -> list:
        """The columns :meth:`evaluate` returns: those of ``variants.csv``
        after its inputs (``peak_<node>_c``, ``t_peak_<node>_s``,
        ``final_<node>_c`` per node, ``t_cross_<node>_s`` per limit,
        ``status``)."""
        return list(self._native.output_columns)

    @property
    def decimals(self) -> dict:
        """The decimals ``variants.csv`` prints each output column with."""
        return {k: d for k, d in self._native.variants_columns if d is not None}

    def design(self, start: int = 0, stop: Optional[int] = None) -> pd.DataFrame:
        """The study's own draws of runs ``start..stop`` (default: all of
        them), as its sweep integrates them: the inputs of ``variants.csv``,
        exactly (the library's design and copula, not a copy). Index: the
        run number (``variant``)."""
        stop = self._native.total_runs if stop is None else stop
        cols = self._native.design(int(start), int(stop))
        names = list(self.uncertain)
        n = len(cols[0]) if cols else 0
        index = pd.RangeIndex(int(start), int(start) + n, name="variant")
        return pd.DataFrame(dict(zip(names, cols)), index=index)

    def quantiles(self, unit) -> pd.DataFrame:
        """The uncertain parameters at independent unit points ``unit``
        (an ``(n, d)`` array, ``d`` the uncertain count, in ``uncertain``'s
        order, each in (0, 1)): each its distribution's quantile, as the
        sweep's designs map a point (no copula: for a correlated input
        model use :mod:`eha_sweep.openturns`' distribution). For a sampler
        that draws in the unit cube (SALib with bounds [0, 1])."""
        a = np.asarray(unit, dtype=np.float64)
        names = list(self.uncertain)
        if a.ndim != 2 or a.shape[1] != len(names):
            raise InputError("inputs", "", f"unit points of shape {a.shape}: need (n, {len(names)}), one column per uncertain parameter ({', '.join(names)})")
        cols = self._native.quantiles([np.ascontiguousarray(a[:, j]) for j in range(a.shape[1])])
        return pd.DataFrame(dict(zip(names, cols)))

    def evaluate(self, inputs, backend: str = "cpu", threads: Optional[int] = None) -> pd.DataFrame:
        """Integrate a batch of parameter sets.

        ``inputs``: a DataFrame, or a dict of equal-length 1-D arrays, keyed
        by parameter name (any parameter the case sets, uncertain or not;
        the others keep the case's values, and those that follow an
        expression of the given ones are recomputed, as in a sweep).

        Returns a DataFrame with one row per input row (the DataFrame's
        index kept) and the output columns of ``variants.csv``, unrounded
        float64, and ``status``: ``ok``, or ``failed: why`` for a row
        outside the network's rules, a step above the row's stability bound,
        or a variant that failed on the backend (its numbers NaN). Bad input
        for the whole batch (an unknown name, unequal lengths, a column that
        is not numeric) raises :class:`InputError`.

        The batch runs on ``backend`` (``"cpu"``, ``"gpu"`` or ``"auto"``, as
        ``eha-sweep run --backend``) in the backend's chunks, on ``threads``
        worker threads (None: every core), with the GIL released.
        """
        if backend not in BACKENDS:
            raise InputError("inputs", "backend", f"{backend!r}: must be \"cpu\", \"gpu\" or \"auto\"")
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, (int, np.integer))):
            raise InputError("inputs", "threads", f"{threads!r}: must be a whole number of threads, or None")
        if threads is not None and threads < 1:
            raise InputError("inputs", "threads", f"{threads}: need at least one thread")
        names, columns, index = _columns(inputs)
        out_names, values, status = self._native.evaluate(names, columns, backend, threads)
        data = dict(zip(out_names, values))
        data["status"] = status
        return pd.DataFrame(data, index=index)


def _columns(inputs):
    """The names, float64 arrays and index of ``inputs``, checked."""
    if isinstance(inputs, pd.DataFrame):
        items = [(c, inputs[c]) for c in inputs.columns]
        index = inputs.index
    elif isinstance(inputs, Mapping):
        items = list(inputs.items())
        index = None
    else:
        raise InputError(
            "inputs", "", f"a {type(inputs).__name__}: give a DataFrame or a dict of 1-D arrays keyed by parameter name"
        )
    names, columns = [], []
    for name, col in items:
        if not isinstance(name, str):
            raise InputError("inputs", str(name), "a column name must be a parameter's name (a string)")
        try:
            a = np.asarray(col, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise InputError("inputs", name, f"not numbers: {e}") from None
        if a.ndim != 1:
            raise InputError("inputs", name, f"an array of shape {a.shape}: every input must be 1-D")
        names.append(name)
        columns.append(np.ascontiguousarray(a))
    if index is None:
        n = len(columns[0]) if columns else 0
        index = pd.RangeIndex(n)
    if columns and len(index) != len(columns[0]):
        raise InputError("inputs", "", f"an index of {len(index)} rows for columns of {len(columns[0])}")
    return names, columns, index
