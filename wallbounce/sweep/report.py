"""A sweep's report from its result table alone: survival against push magnitude per configuration
(with and without arm contacts), failure reasons, and a JSON summary.

Survival counts the trials that ran (an exception is the tool's failure, not the robot's: counted
apart). The push at which survival drops below 90 % comes from a logistic fit of success against push
magnitude (maximum likelihood, a small ridge so that a sample without overlap still gives a number),
with its 95 % interval (the delta method on the fit's curvature), `extrapolated` when it lies outside
the pushes sampled, and the first magnitude bin below 90 % beside it as a model-free check. A bin's
survival interval, and each configuration's overall one, is the exact binomial (Clopper-Pearson)
95 % interval. The ratio of the two configurations' limits is given only when both lie inside the
pushes sampled (an extrapolated limit says only that the fit's curve passes 90 % somewhere else).

A paired sweep's rows (`params.pair`, spec.SweepSpec.paired) also give `paired`: over the pairs whose
two runs both completed, how many survived both ways, with arm contacts only, with the ball drive
only, neither, and the exact McNemar test of the discordant pairs (two-sided, the binomial test of
"arms only" among them at one half): `significant` at 95 %, and which way.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from scipy.stats import binomtest

from wallbounce.sweep.results import EXCEPTION_PREFIX, read_rows

SURVIVAL = 0.9
CONFIDENCE = 0.95
Z_95 = 1.959963984540054  # the standard normal's 97.5 % quantile
CONFIG_LABELS = {True: "arm_contacts", False: "ball_drive_only", None: "base"}


def summarize(rows: list[dict]) -> dict:
    """The JSON summary of a table's rows (see the module doc)."""
    groups = {label: [r for r in rows if r["params"].get("arm_contacts") is flag]
              for flag, label in CONFIG_LABELS.items()}
    groups = {label: group for label, group in groups.items() if group}
    edges = _bin_edges(rows, max((len(g) for g in groups.values()), default=0))
    configs = {label: _configuration(group, edges) for label, group in groups.items()}
    summary = {"trials": len(rows), "completed": sum(not is_exception(r) for r in rows),
               "survival_threshold": SURVIVAL, "configurations": configs,
               "throughput": _throughput(rows)}
    summary["ratio_arm_contacts_to_ball_drive_only"] = _limit_ratio(configs)
    if any("pair" in r["params"] for r in rows):
        summary["paired"] = paired_outcomes(rows)
    return summary


def _limit_ratio(configs: dict):
    """Arms' 90 % limit over the ball drive's, or None unless both are fitted inside the sampled range."""
    limits = [configs.get(label, {}).get("push_at_90_percent", {}) for label in ("arm_contacts", "ball_drive_only")]
    if not all(limit.get("logistic") and not limit.get("extrapolated") for limit in limits):
        return None
    return limits[0]["logistic"] / limits[1]["logistic"]


def clopper_pearson(successes: int, n: int, confidence: float = CONFIDENCE):
    """The exact (Clopper-Pearson) interval [low, high] of a binomial proportion; None for n = 0."""
    if n == 0:
        return None
    interval = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="exact")
    return [float(interval.low), float(interval.high)]


def mcnemar_exact(arms_only: int, ball_only: int) -> float:
    """The exact McNemar test's two-sided p-value: the binomial test of `arms_only` among the
    discordant pairs at one half (1.0 when there is none)."""
    discordant = arms_only + ball_only
    return float(binomtest(arms_only, discordant, 0.5).pvalue) if discordant else 1.0


def paired_outcomes(rows: list[dict]) -> dict:
    """The paired comparison of a paired sweep's rows (see the module doc)."""
    pairs: dict[int, dict] = {}
    for r in rows:
        if "pair" in r["params"]:
            pairs.setdefault(r["params"]["pair"], {})[bool(r["params"].get("arm_contacts"))] = r
    complete = {k: p for k, p in sorted(pairs.items())
                if len(p) == 2 and not any(is_exception(r) for r in p.values())}
    outcome = {k: (bool(p[True]["success"]), bool(p[False]["success"])) for k, p in complete.items()}
    only_arms = [k for k, (arms, ball) in outcome.items() if arms and not ball]
    only_ball = [k for k, (arms, ball) in outcome.items() if ball and not arms]
    both = sum(arms and ball for arms, ball in outcome.values())
    n, b, c = len(complete), len(only_arms), len(only_ball)
    p_value = mcnemar_exact(b, c)
    significant = p_value < 1 - CONFIDENCE
    return {"pairs": len(pairs), "complete_pairs": n, "incomplete_pairs": len(pairs) - n,
            "both_survived": both, "only_arm_contacts_survived": b, "only_ball_drive_survived": c,
            "neither_survived": n - both - b - c,
            "survival_arm_contacts": (both + b) / n if n else None,
            "survival_ball_drive_only": (both + c) / n if n else None,
            "interval_95_arm_contacts": clopper_pearson(both + b, n),
            "interval_95_ball_drive_only": clopper_pearson(both + c, n),
            "survival_difference": (b - c) / n if n else None,
            "mcnemar_exact_p": p_value, "significant": significant,
            "better": ("arm_contacts" if b > c else "ball_drive_only") if significant else None,
            "pairs_only_arm_contacts_survived": only_arms, "pairs_only_ball_drive_survived": only_ball}


def _bin_edges(rows: list[dict], per_configuration: int):
    """Push-magnitude bins shared by all configurations (so their curves compare bin by bin)."""
    magnitudes = [r["params"]["push_magnitude"] for r in rows if "push_magnitude" in r["params"]]
    if not magnitudes:
        return None
    count = int(np.clip(round(math.sqrt(per_configuration)), 1, 12))
    low, high = min(magnitudes), max(magnitudes)
    return np.linspace(low, high if high > low else low + 1.0, count + 1)


def is_exception(row: dict) -> bool:
    """The trial raised (the tool failed, not the robot): it did not complete."""
    return str(row.get("failure") or "").startswith(EXCEPTION_PREFIX)


def _configuration(rows: list[dict], edges) -> dict:
    ran = [r for r in rows if not is_exception(r)]
    reasons = {}
    for r in rows:
        key = "exception" if is_exception(r) else (r["failure"] or "survived")
        reasons[key] = reasons.get(key, 0) + 1
    survived = sum(r["success"] for r in ran)
    out = {"trials": len(rows), "ran": len(ran), "survived": survived,
           "survival": survived / len(ran) if ran else None, "interval_95": clopper_pearson(survived, len(ran)),
           "outcomes": dict(sorted(reasons.items())),
           "not_returned": sum(bool(r.get("not_returned")) for r in ran),
           "body_touched_wall": sum(bool(r.get("body_touched_wall")) for r in ran),
           "median_max_lean_deg": _median([r["max_lean_deg"] for r in ran]),
           "median_solve_time_s": _solve_times(ran)}
    pushed = [r for r in ran if "push_magnitude" in r["params"]]
    if pushed:
        magnitude = np.array([r["params"]["push_magnitude"] for r in pushed])
        success = np.array([bool(r["success"]) for r in pushed])
        out["bins"] = _bins(magnitude, success, edges)
        out["push_at_90_percent"] = _threshold(magnitude, success, out["bins"])
    return out


def _median(values):
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def _solve_times(rows) -> dict:
    names = sorted({name for r in rows for name in r["run"].get("solve_time", {})})
    return {name: _median([r["run"]["solve_time"].get(name, {}).get("median") for r in rows]) for name in names}


def _bins(magnitude: np.ndarray, success: np.ndarray, edges: np.ndarray) -> list[dict]:
    count = len(edges) - 1
    index = np.clip(np.searchsorted(edges, magnitude, side="right") - 1, 0, count - 1)
    bins = []
    for k in range(count):
        inside = success[index == k]
        n, s = len(inside), int(inside.sum())
        bins.append({"low": float(edges[k]), "high": float(edges[k + 1]), "trials": n, "survived": s,
                     "survival": s / n if n else None, "interval_95": clopper_pearson(s, n)})
    return bins


def logistic_fit(x: np.ndarray, y: np.ndarray, ridge: float = 1e-3, iterations: int = 100, covariance=False):
    """(a, b) of P(y) = 1 / (1 + exp(-(a + b x))) by Newton's method on the penalised likelihood.
    With `covariance`, also the inverse of the penalised likelihood's curvature at (a, b): their
    covariance, ((a, b), covariance)."""
    scale = max(float(np.abs(x).max()), 1e-9)
    X = np.column_stack([np.ones_like(x), x / scale])
    w = np.zeros(2)
    for _ in range(iterations):
        p = 1 / (1 + np.exp(-np.clip(X @ w, -30, 30)))
        gradient = X.T @ (y - p) - ridge * w
        hessian = X.T @ (X * (p * (1 - p))[:, None]) + ridge * np.eye(2)
        step = np.linalg.solve(hessian, gradient)
        w += step
        if np.abs(step).max() < 1e-10:
            break
    coefficients = float(w[0]), float(w[1] / scale)
    if not covariance:
        return coefficients
    p = 1 / (1 + np.exp(-np.clip(X @ w, -30, 30)))
    unscale = np.diag([1.0, 1.0 / scale])
    hessian = X.T @ (X * (p * (1 - p))[:, None]) + ridge * np.eye(2)
    return coefficients, unscale @ np.linalg.inv(hessian) @ unscale


def _threshold(magnitude: np.ndarray, success: np.ndarray, bins: list[dict]) -> dict:
    below = next((b for b in bins if b["survival"] is not None and b["survival"] < SURVIVAL), None)
    out = {"logistic": None, "first_bin_below": [below["low"], below["high"]] if below else None,
           "note": ""}
    if success.all():
        out["note"] = f"survival stays at 100 % up to {magnitude.max():.1f} N, the largest push tried"
        return out
    if not success.any():
        out["note"] = f"no trial survived, from {magnitude.min():.1f} N"
        return out
    (a, b), covariance = logistic_fit(magnitude, success.astype(float), covariance=True)
    if b >= 0:
        out["note"] = "survival does not fall with push magnitude in this sample"
        return out
    limit = (math.log(SURVIVAL / (1 - SURVIVAL)) - a) / b
    gradient = np.array([-1.0 / b, -limit / b])  # of the limit, by (a, b)
    half = Z_95 * math.sqrt(max(float(gradient @ covariance @ gradient), 0.0))
    sampled = [float(magnitude.min()), float(magnitude.max())]
    out.update(logistic=limit, logistic_coefficients=[a, b], interval_95=[limit - half, limit + half],
               sampled_range=sampled, extrapolated=not sampled[0] <= limit <= sampled[1])
    if limit < sampled[0]:
        out["note"] = (f"survival is below 90 % already at the smallest push sampled, {sampled[0]:.1f} N: "
                       f"the fit's 90 % point, {limit:.1f} N, is extrapolated below the pushes sampled")
    elif out["extrapolated"]:
        out["note"] = (f"extrapolated: the fit puts 90 % at {limit:.1f} N, outside the "
                       f"{sampled[0]:.1f} to {sampled[1]:.1f} N sampled")
    return out


def _throughput(rows: list[dict]) -> list[dict]:
    sessions = {}
    for r in rows:
        run = r["run"]
        sessions.setdefault((run.get("executor"), run.get("session")), []).append(run)
    out = []
    for (executor, session), runs in sessions.items():
        elapsed = max(r["finished_at"] for r in runs) - min(r["started_at"] for r in runs)
        out.append({"executor": executor, "session": session, "trials": len(runs), "elapsed_s": elapsed,
                    "trials_per_minute": 60 * len(runs) / elapsed if elapsed > 0 else None,
                    "median_trial_wall_time_s": _median([r["wall_time"] for r in runs])})
    return out


def write_report(table: str | Path, output: str | Path | None = None) -> dict:
    """Reads the table (results.jsonl or its directory), writes summary.json, survival.png and
    failures.png into `output` (default: the table's directory) and returns the summary."""
    table = Path(table)
    skipped = []
    rows = read_rows(table, skipped)
    output = Path(output) if output else (table if table.is_dir() else table.parent)
    output.mkdir(parents=True, exist_ok=True)
    summary = summarize(rows)
    summary["skipped_rows"] = skipped
    (output / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    _plot_survival(summary, output / "survival.png")
    _plot_failures(summary, output / "failures.png")
    return summary


def _plot_survival(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(7, 4.2))
    for label, config in summary["configurations"].items():
        bins = [b for b in config.get("bins", []) if b["trials"]]
        if not bins:
            continue
        centres = np.array([(b["low"] + b["high"]) / 2 for b in bins])
        rate = np.array([b["survival"] for b in bins])
        interval = np.array([b["interval_95"] for b in bins])
        # Clipped: at a rate of 0 or 1 rounding can put the rate a hair outside its interval.
        errors = np.clip([rate - interval[:, 0], interval[:, 1] - rate], 0.0, None)
        line = axis.errorbar(centres, rate, yerr=errors, fmt="o",
                             capsize=3, label=f"{label.replace('_', ' ')} ({config['ran']} trials)")
        threshold = config["push_at_90_percent"]
        if threshold.get("logistic_coefficients"):
            a, b = threshold["logistic_coefficients"]
            x = np.linspace(bins[0]["low"], bins[-1]["high"], 200)
            axis.plot(x, 1 / (1 + np.exp(-(a + b * x))), color=line[0].get_color(), alpha=0.7)
            axis.axvline(threshold["logistic"], color=line[0].get_color(), linestyle=":")
    axis.axhline(SURVIVAL, color="grey", linewidth=0.8, linestyle="--")
    axis.set_xlabel("push magnitude (N)")
    axis.set_ylabel("survival rate")
    axis.set_ylim(-0.05, 1.05)
    if axis.get_legend_handles_labels()[0]:  # no pushed trial completed: nothing to label
        axis.legend(loc="lower left")
    axis.set_title("Survival against push magnitude (95 % intervals; dotted: 90 % point)")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def _plot_failures(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    configs = summary["configurations"]
    reasons = sorted({reason for c in configs.values() for reason in c["outcomes"]})
    figure, axis = plt.subplots(figsize=(7, 3.6))
    width = 0.8 / max(len(configs), 1)
    for k, (label, config) in enumerate(configs.items()):
        counts = [config["outcomes"].get(reason, 0) for reason in reasons]
        axis.bar(np.arange(len(reasons)) + k * width, counts, width, label=label.replace("_", " "))
    axis.set_xticks(np.arange(len(reasons)) + width * (len(configs) - 1) / 2, reasons)
    axis.set_ylabel("trials")
    axis.legend()
    axis.set_title("Outcomes")
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
