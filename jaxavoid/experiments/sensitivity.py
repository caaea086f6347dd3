"""Global sensitivity analysis of sweep outputs with SALib: Sobol indices and Morris screening.

Sobol (Saltelli 2002, 2010; SALib ``analyze.sobol``) decomposes the variance of an output Y = f(X) over the
independent, uniformly distributed inputs X_1…X_D of a :func:`jaxavoid.samplers.sobol` design:

    S1_i = Var(E[Y | X_i]) / Var(Y)            first order: the share of Var(Y) due to X_i alone
    ST_i = E[Var(Y | X_~i)] / Var(Y)            total: X_i's share including all its interactions (ST_i ≥ S1_i)

estimated from the N·(D + 2) rows of the design (A, B and the D matrices AB_i). ``S1_conf`` and ``ST_conf`` are
half-widths of bootstrap confidence intervals (``conf_level``, default 95 %, ``num_resamples`` resamples of the N
base rows): the estimate ± conf.

Morris (Morris 1991, Campolongo et al. 2007; SALib ``analyze.morris``) on a :func:`jaxavoid.samplers.morris`
design: along each of r trajectories every input moves once by Δ (in units of its range), giving elementary
effects EE_i = (f(x + Δ·e_i) − f(x)) / Δ; ``mu`` is their mean, ``mu_star`` the mean of |EE_i| (importance),
``sigma`` their standard deviation (non-linearity or interactions), ``mu_star_conf`` the bootstrap half-width.
For f linear in x_i with slope a_i, EE_i = a_i·(high_i − low_i) on every trajectory: mu* = |a_i|·range, σ = 0.

Outputs are given per parameter set in the design's row order: a DataFrame (one column per output) or a mapping
name → (P,) array. An output that is constant over the design, or undefined (NaN or ±inf) for some sets — for
example the mean time to goal of a set without any success — gets NaN indices and a ``note`` saying why, since
neither estimator is defined for it.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments.aggregates import output_column
from jaxavoid.experiments.samplers import Design

SOBOL_COLUMNS = ("output", "parameter", "S1", "S1_conf", "ST", "ST_conf", "note")
MORRIS_COLUMNS = ("output", "parameter", "mu", "mu_star", "sigma", "mu_star_conf", "note")


def sobol_indices(design: Design, outputs, *, num_resamples: int = 1000, conf_level: float = 0.95,
                  seed: int = 0) -> pd.DataFrame:
    """First-order and total Sobol indices with confidence half-widths, one row per (output, parameter)."""
    from SALib.analyze import sobol as salib_sobol

    _require(design, "sobol")
    second_order = bool(design.options.get("second_order", False))

    def indices_of(values):
        # SALib skips seeding for a falsy seed (0); a Generator is always honoured.
        indices = salib_sobol.analyze(design.problem(), values, calc_second_order=second_order,
                                      num_resamples=num_resamples, conf_level=conf_level, print_to_console=False,
                                      seed=np.random.default_rng(seed))
        return [(float(indices["S1"][i]), float(indices["S1_conf"][i]), float(indices["ST"][i]),
                 float(indices["ST_conf"][i])) for i in range(len(design.names))]

    return _per_output(design, outputs, indices_of, SOBOL_COLUMNS)


def morris_indices(design: Design, outputs, *, num_resamples: int = 1000, conf_level: float = 0.95,
                   seed: int = 0) -> pd.DataFrame:
    """Morris μ, μ*, σ and μ*'s confidence half-width, one row per (output, parameter)."""
    from SALib.analyze import morris as salib_morris

    _require(design, "morris")

    def indices_of(values):
        indices = salib_morris.analyze(design.problem(), design.values, values, num_resamples=num_resamples,
                                       conf_level=conf_level, print_to_console=False,
                                       num_levels=int(design.options["levels"]), seed=seed)
        return [(float(indices["mu"][i]), float(indices["mu_star"][i]), float(indices["sigma"][i]),
                 float(indices["mu_star_conf"][i])) for i in range(len(design.names))]

    return _per_output(design, outputs, indices_of, MORRIS_COLUMNS)


def analyse(design: Design, outputs, **options) -> pd.DataFrame:
    """Sobol indices for a Sobol design, Morris indices for a Morris design (other designs are refused)."""
    if design.sampler == "sobol":
        return sobol_indices(design, outputs, **options)
    if design.sampler == "morris":
        return morris_indices(design, outputs, **options)
    raise ValidationError(f"sensitivity indices need a 'sobol' or 'morris' design, got {design.sampler!r}")


def analyse_sweep(results, outputs=None, **options) -> pd.DataFrame:
    """:func:`analyse` of a finished sweep (:class:`jaxavoid.experiments.sweep_storage.SweepResults`) for the named
    outputs (default: the manifest's), taken from its aggregate table (``"mean_return"`` → ``episode_return_mean``,
    ...)."""
    if not results.complete:
        raise ValidationError(f"the sweep in {results.out_dir} is not complete (missing chunks "
                              f"{list(results.missing_chunks)[:5]}); resume it before the analysis")
    names = list(outputs) if outputs is not None else list(results.manifest["analysis"]["outputs"])
    aggregate = results.aggregate
    if not np.array_equal(aggregate["set"].to_numpy(), np.arange(results.design.count)):
        raise ValidationError("the aggregate table does not hold every set of the design exactly once")
    frame = pd.DataFrame({name: aggregate[output_column(name)].to_numpy(dtype=float) for name in names})
    return analyse(results.design, frame, **options)


def _require(design: Design, sampler: str) -> None:
    if not isinstance(design, Design) or design.sampler != sampler:
        got = design.sampler if isinstance(design, Design) else type(design).__name__
        raise ValidationError(f"{sampler} indices need a {sampler!r} design (jaxavoid.samplers.{sampler}), got {got!r}")


def _per_output(design: Design, outputs, indices_of, columns) -> pd.DataFrame:
    """One row per (output, parameter): the four numbers ``indices_of(values)`` gives per parameter, or NaN and a
    note where the output is undefined or constant."""
    frame = _outputs_frame(design, outputs)
    rows = []
    for output in frame.columns:
        values = frame[output].to_numpy(dtype=float)
        note = _undefined(values)
        numbers = [(np.nan,) * 4] * len(design.names) if note else indices_of(values)
        rows += [(output, name, *row, note) for name, row in zip(design.names, numbers, strict=True)]
    return pd.DataFrame(rows, columns=list(columns))


def _outputs_frame(design: Design, outputs) -> pd.DataFrame:
    frame = outputs if isinstance(outputs, pd.DataFrame) else pd.DataFrame(
        {name: np.asarray(values, dtype=float).ravel() for name, values in dict(outputs).items()})
    if frame.shape[1] == 0:
        raise ValidationError("no outputs to analyse")
    if len(frame) != design.count:
        raise ValidationError(f"outputs have {len(frame)} rows but the design has {design.count} parameter sets "
                              "(one value per set, in the design's order)")
    return frame


def _undefined(values: np.ndarray) -> str:
    bad = ~np.isfinite(values)
    if bad.any():
        return f"undefined (NaN or inf) for {int(bad.sum())} of {values.size} parameter sets"
    if np.ptp(values) <= np.finfo(float).eps * max(1.0, float(np.abs(values).max())):
        return "constant over the design (indices undefined)"
    return ""
