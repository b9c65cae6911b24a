"""OpenTURNS adapter: a case as an ``ot.Function`` and its input model as an
``ot.Distribution``, so that an OpenTURNS study of eha-sweep needs no
hand-copied input model and calls the engine one batch at a time.

>>> import openturns as ot, eha_sweep, eha_sweep.openturns as eot
>>> case = eha_sweep.load("sweeps/rare-hot-day.toml")
>>> X = ot.RandomVector(eot.distribution(case))
>>> g = eot.function(case, list(case.uncertain), "peak_pump_outlet_c")
>>> event = ot.ThresholdEvent(ot.CompositeRandomVector(g, X), ot.Greater(), 92.0)
"""

from __future__ import annotations

import math
from typing import Optional, Sequence, Union

import numpy as np

try:
    import openturns as ot
except ImportError as e:  # pragma: no cover - depends on the environment
    raise ImportError(
        "eha_sweep.openturns needs OpenTURNS: pip install openturns (or pip install './python[openturns]')"
    ) from e

from ._case import Case
from ._errors import InputError

__all__ = ["distribution", "function", "marginal"]


def marginal(name: str, dist: dict, file: str = "") -> "ot.Distribution":
    """The OpenTURNS distribution of one uncertain parameter, from its dict
    in the sweep file's syntax (``Case.uncertain[name]``): the same quantile
    function as the sweep's ``sampling::Dist``."""
    kind = dist.get("dist")
    if kind == "uniform":
        d = ot.Uniform(dist["min"], dist["max"])
    elif kind == "normal":
        d = ot.Normal(dist["mean"], dist["std"])
    elif kind == "truncnormal":
        d = ot.TruncatedNormal(dist["mean"], dist["std"], dist["min"], dist["max"])
    elif kind == "lognormal":
        # ln X ~ N(ln median, sigma^2)
        d = ot.LogNormal(math.log(dist["median"]), dist["sigma"], 0.0)
    elif kind == "triangular":
        d = ot.Triangular(dist["min"], dist["mode"], dist["max"])
    else:
        raise InputError(file, f"uncertain.{name}.dist", f"{kind!r}: no OpenTURNS counterpart known to eha_sweep")
    d.setDescription([name])
    return d


def distribution(case: Case) -> "ot.Distribution":
    """The input model of a case's ``[uncertain]`` and ``[[correlation]]``:
    its marginals joined by the Gaussian copula of the normal-score
    correlation ``R = 2 sin(pi rho_s / 6)`` (``Case.normal_correlation``),
    the copula the sweep's Monte Carlo and Sobol designs, its rare-event
    study and its Shapley permutations sample. The iso-probabilistic
    transform of this distribution (``u = L^-1 Phi^-1(F(x))``) is the
    standard space of the rare-event study.

    (A Latin hypercube sweep with ``[[correlation]]`` imposes the rank
    correlation by Iman-Conover instead, which has the same marginals and
    the same rank correlation in the limit.)
    """
    unc = case.uncertain
    if not unc:
        raise InputError(case.file, "uncertain", "the case declares no uncertain parameter")
    margs = [marginal(k, d, case.file) for k, d in unc.items()]
    r = case.normal_correlation.to_numpy()
    if np.array_equal(r, np.eye(len(margs))):
        copula = ot.IndependentCopula(len(margs))
    else:
        m = ot.CorrelationMatrix(len(margs))
        for i in range(len(margs)):
            for j in range(i):
                m[i, j] = float(r[i, j])
        copula = ot.NormalCopula(m)
    joint = getattr(ot, "JointDistribution", None) or ot.ComposedDistribution
    d = joint(margs, copula)
    d.setDescription(list(unc))
    return d


def function(
    case: Case,
    inputs: Optional[Sequence[str]] = None,
    output: Union[str, Sequence[str]] = None,
    backend: str = "cpu",
    threads: Optional[int] = None,
) -> "ot.Function":
    """The case as an ``ot.Function`` from the parameters ``inputs`` (by
    default the uncertain ones, in the order of :func:`distribution`) to the
    output column(s) ``output`` of ``variants.csv`` (for example
    ``"peak_pump_outlet_c"``).

    Vectorised: OpenTURNS hands whole samples to ``func_sample``, and each
    becomes one :meth:`Case.evaluate` batch on ``backend``. A variant that
    ran away thermally (the oil law's leakage reached the pump flow) gives
    ``+inf`` for every temperature and time, as the project's rare-event
    study counts it (an exceedance of every limit); any other failed
    variant gives NaN.
    """
    if inputs is None:
        inputs = list(case.uncertain)
    inputs = list(inputs)
    if output is None:
        raise InputError("inputs", "output", "name the output column(s), for example \"peak_pump_outlet_c\"")
    outputs = [output] if isinstance(output, str) else list(output)
    known = case.output_columns
    for o in outputs:
        if o not in known or o == "status":
            close = [k for k in known if k != "status"]
            raise InputError("inputs", o, f"not a numeric output column; one of {', '.join(close)}")

    def batch(x):
        a = np.asarray(x, dtype=np.float64).reshape(-1, len(inputs))
        df = case.evaluate({k: a[:, j] for j, k in enumerate(inputs)}, backend=backend, threads=threads)
        y = df[outputs].to_numpy(dtype=np.float64, copy=True)
        runaway = df["status"].str.startswith("failed: runaway").to_numpy()
        y[runaway, :] = np.inf
        return y

    def one(x):
        return batch([x])[0]

    f = ot.PythonFunction(len(inputs), len(outputs), func=one, func_sample=batch)
    f.setInputDescription(inputs)
    f.setOutputDescription(outputs)
    return f
