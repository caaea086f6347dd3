"""The comparison as text: the summary with intervals, the paired differences, the response and path tests, and
the whole report that ``jaxavoid compare`` prints (:func:`report`)."""

from __future__ import annotations

import math

from jaxavoid.experiments.compare import PATH_TEST_OBSTACLES, Comparison
from jaxavoid.experiments.stats import format_interval, format_number
from jaxavoid.model.metrics import DIMENSIONLESS_UNITS, METRIC_UNITS


def _decimals_for(metric: str) -> int:
    if "_rate" in metric:
        return 1
    if metric.startswith("decision_latency"):
        return 4
    return 2


def _cell(row, metric: str) -> str:
    scale = 100.0 if "_rate" in metric else 1.0
    unit = "%" if "_rate" in metric else ""
    decimals = _decimals_for(metric)
    mean = f"{format_number(row['mean'] * scale, decimals)}{unit}"
    interval = format_interval(row["ci_low"], row["ci_high"], decimals, scale)
    return mean if interval == "n/a" else f"{mean} {interval}"


def summary_table(comparison: Comparison) -> str:
    """The summary as aligned text: one line per metric, one column per method (mean [95 % CI])."""
    summary = comparison.summary
    methods = list(dict.fromkeys(summary["method"]))
    metrics = list(dict.fromkeys(summary["metric"]))
    cells = {(r["method"], r["metric"]): _cell(r, r["metric"]) for _, r in summary.iterrows()}
    width = max(len(text) for text in cells.values()) + 2
    name_width = max(len(m) for m in metrics) + 9
    lines = [f"{'metric':<{name_width}}" + "".join(f"{m:>{width}}" for m in methods)]
    for metric in metrics:
        unit = METRIC_UNITS.get(metric, "")
        unit = "" if unit in DIMENSIONLESS_UNITS else unit  # the table labels physical units only
        label = f"{metric} ({unit})" if unit else metric
        lines.append(f"{label:<{name_width}}" + "".join(f"{cells[(m, metric)]:>{width}}" for m in methods))
    return "\n".join(lines)


def differences_table(comparison: Comparison) -> str:
    """Paired differences paper − reference, with their intervals and verdicts."""
    lines = [f"{'paper minus':<12}{'metric':<26}{'difference':>12}  {'95% CI':<22}{'n':>6}  verdict"]
    for _, row in comparison.differences.iterrows():
        scale = 100.0 if "_rate" in row["metric"] else 1.0
        decimals = _decimals_for(row["metric"])
        difference = format_number(row["difference"] * scale, decimals)
        interval = format_interval(row["ci_low"], row["ci_high"], decimals, scale)
        lines.append(f"{row['reference']:<12}{row['metric']:<26}{difference:>12}  "
                     f"{interval:<22}{row['n']:>6}  {row['verdict']}")
    lines.append("(rates in percentage points; time_to_goal and path_length over roads both methods finish)")
    return "\n".join(lines)


def response_table(comparison: Comparison) -> str:
    """The response tests: one line per method × kind × distance."""
    lines = [f"{'method':<7}{'obstacle':<12}{'ahead':>6}  {'outcome':<10}{'threat at':>10}{'reaction':>10}"
             f"{'latency (median)':>18}{'per vehicle @batch':>20}"]
    for _, row in comparison.response.iterrows():
        threat = "-" if not math.isfinite(row["first_threat_time"]) else f"{row['first_threat_time']:.2f} s"
        reaction = "-" if not math.isfinite(row["reaction_time"]) else f"{row['reaction_time']:.2f} s"
        lines.append(f"{row['method']:<7}{row['kind']:<12}{row['distance']:>4.0f} m  {row['outcome']:<10}"
                     f"{threat:>10}{reaction:>10}{row['decision_latency_ms']:>15.4f} ms"
                     f"{row['decision_latency_amortised_ms']:>17.6f} ms")
    return "\n".join(lines)


def path_table(comparison: Comparison) -> str:
    """The path tests: one line per seed × method."""
    lines = [f"{'seed':<6}{'method':<8}{'outcome':<11}{'path':>9}{'time':>9}{'clearance':>11}{'reversals':>11}"
             f"{'manoeuvres w/o threat':>23}"]
    for _, row in comparison.path_tests.iterrows():
        time_text = "-" if not math.isfinite(row["time_to_goal"]) else f"{row['time_to_goal']:.2f} s"
        clearance = "-" if not math.isfinite(row["min_clearance"]) else f"{row['min_clearance']:.2f} m"
        lines.append(f"{row['seed']:<6}{row['method']:<8}{row['outcome']:<11}{row['path_length']:>7.1f} m"
                     f"{time_text:>9}{clearance:>11}{row['steering_reversals']:>11}"
                     f"{row['maneuvers_without_threat']:>23}")
    return "\n".join(lines)


def report(comparison: Comparison) -> str:
    """Everything :func:`compare` measured, as the text ``jaxavoid compare`` prints."""
    machine, settings = comparison.machine, comparison.settings
    horizon, dt = settings["horizon"], settings["dt"]
    sections = [
        f"Machine: {machine['cpu']}, {machine['cores']} cores, {machine['system']}; Python {machine['python']}, "
        f"JAX {machine['jax']} on {machine['platform']} ({machine['devices']} devices), jaxavoid {machine['jaxavoid']}",
        "",
        f"Random roads: {settings['scenarios']} scenarios (random_road seed {settings['seed']}), horizon {horizon} "
        f"steps ({horizon * dt:g} s); mean [95% CI, normal approximation]",
        summary_table(comparison),
        "",
        "Paired differences on the same roads (significant where the interval excludes 0)",
        differences_table(comparison),
        "",
        f"Response tests (the paper's road, vehicle at 10 m/s): reaction time in simulated seconds (step "
        f"{dt:g} s); decision latency under jit, median of {settings['latency_calls']} calls, and per vehicle in a "
        f"batch of {settings['latency_batch']}",
        response_table(comparison),
        "",
        f"Path tests (straight 150 m road, {PATH_TEST_OBSTACLES} random obstacles per seed)",
        path_table(comparison),
    ]
    return "\n".join(sections)
