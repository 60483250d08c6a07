"""Thesis Ch. 4 density-fitting experiments: BIC against K, convergence, fuzziness.

Pure Python drivers: the recipe ``recipes/density_benchmark.py`` composes the configuration and
calls these; plotting imports matplotlib lazily.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from pathlib import Path

import numpy as np
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning

logger = logging.getLogger(__name__)


def fit_quietly(model, X):
    """Fit, turning ConvergenceWarnings into a log line; returns (model, seconds)."""
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        model.fit(X)
    for warning in caught:
        if issubclass(warning.category, ConvergenceWarning):
            logger.debug("%s: %s", type(model).__name__, warning.message)
    return model, time.perf_counter() - start


def bic_grid(datasets: dict, models: dict, n_components, max_iter: int, progress=None) -> list[dict]:
    """Fit every model at every K on every data set (Fig. 4.1).

    Parameters
    ----------
    datasets : dict of str to ndarray (n_samples, n_features)
    models : dict of str to estimator
        Cloned and given ``n_components=K, max_iter=max_iter``.
    n_components : list of int
    max_iter : int
    progress : callable, optional
        Called once per fit (e.g. a tqdm ``update``).

    Returns
    -------
    list of dict
        One row per fit: dataset, model, K, bic, mean_log_likelihood, n_iter, converged,
        seconds and the per-iteration ``lower_bounds``. Fits with K > n_samples are skipped.
    """
    rows = []
    for dataset, X in datasets.items():
        for name, model in models.items():
            for K in n_components:
                if K > len(X):
                    continue
                estimator, seconds = fit_quietly(clone(model).set_params(n_components=K, max_iter=max_iter), X)
                rows.append(
                    {
                        "dataset": dataset, "model": name, "K": K, "bic": float(estimator.bic(X)),
                        "mean_log_likelihood": float(estimator.score(X)), "n_iter": int(estimator.n_iter_),
                        "converged": bool(estimator.converged_), "seconds": seconds,
                        "lower_bounds": [float(v) for v in estimator.lower_bounds_],
                    }
                )
                if progress is not None:
                    progress()
    return rows


def best_rows(rows: list[dict]) -> dict:
    """The lowest-BIC row of every (dataset, model)."""
    best = {}
    for row in rows:
        key = (row["dataset"], row["model"])
        if key not in best or row["bic"] < best[key]["bic"]:
            best[key] = row
    return best


def iterations_to_fraction(trace, fraction: float = 0.99) -> int:
    """First iteration (1-based) whose log-likelihood reaches ``fraction`` of the run's total
    gain ``max(trace) - trace[0]``; 1 for a flat trace."""
    trace = np.asarray(trace, dtype=float)
    gain = trace.max() - trace[0]
    if not gain > 0:
        return 1
    return int(np.argmax(trace >= trace[0] + fraction * gain)) + 1


def fuzziness_traces(X, model, values, max_iter: int) -> dict:
    """Log-likelihood per iteration of ``model`` for each fuzziness (Fig. 4.5).

    The runs use ``tol=0`` and no early stop so that every trace has ``max_iter`` points.

    Returns
    -------
    dict of str to dict
        ``{"posterior" or str(m): {"trace": [...], "iterations_to_99": int, "final": float}}``
    """
    out = {}
    for value in values:
        estimator = clone(model).set_params(fuzziness=value, max_iter=max_iter, tol=0.0, n_iter_no_change=None)
        estimator, _ = fit_quietly(estimator, X)
        trace = [float(v) for v in estimator.lower_bounds_]
        label = "posterior" if value is None else f"{value:g}"
        out[label] = {"trace": trace, "iterations_to_99": iterations_to_fraction(trace), "final": max(trace)}
    return out


def claims(rows: list[dict], fuzziness: dict, low_k: int = 4) -> dict:
    """Check the thesis's Ch. 4 claims against the measurements.

    1. On curved and structured data, CGMM (FE or EO) reaches a lower BIC than GMM and FGMM at
       every K ≤ ``low_k``.
    2. Fuzziness near 1 (the smallest m tried) reaches 99 % of its final gain in fewer
       iterations than the posterior.

    Returns
    -------
    dict with "bic" (per data set: held or not, with the BIC margins) and "fuzziness".
    """
    curved_sets = {"curved_2d", "curved_3d", "glyph_6", "glyph_O", "glyph_R", "spring"}
    table = {}
    for row in rows:
        table[(row["dataset"], row["model"], row["K"])] = row["bic"]
    bic_claims = {}
    for dataset in sorted({r["dataset"] for r in rows}):
        ks = sorted({r["K"] for r in rows if r["dataset"] == dataset and r["K"] <= low_k})
        margins = []
        for K in ks:
            cgmm = min(table.get((dataset, m, K), math.inf) for m in ("FE", "EO"))
            flat = min(table.get((dataset, m, K), math.inf) for m in ("GMM", "FGMM"))
            margins.append(flat - cgmm)
        bic_claims[dataset] = {
            "curved_or_structured": dataset in curved_sets,
            "held": bool(margins) and all(m > 0 for m in margins),
            "margin_per_K": dict(zip(ks, margins)),
        }
    fuzzy_claims = {}
    for dataset, runs in fuzziness.items():
        numeric = sorted((float(k), v) for k, v in runs.items() if k != "posterior")
        if "posterior" not in runs or not numeric:
            continue
        smallest_m, run = numeric[0]
        fuzzy_claims[dataset] = {
            "m": smallest_m,
            "iterations_m": run["iterations_to_99"],
            "iterations_posterior": runs["posterior"]["iterations_to_99"],
            "final_m": run["final"],
            "final_posterior": runs["posterior"]["final"],
            "held": run["iterations_to_99"] < runs["posterior"]["iterations_to_99"],
        }
    return {"bic": bic_claims, "fuzziness": fuzzy_claims}


def save_figure(fig, path: Path, dpi: int = 90, rect=(0, 0, 1, 1)) -> Path:
    """Lay out (within ``rect``, figure fractions), write and close a figure; returns its path."""
    import matplotlib.pyplot as plt

    fig.tight_layout(rect=rect)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def pyplot():
    """matplotlib.pyplot on the Agg backend (the figures need the ``viz`` extra)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover
        raise ImportError("The figures need matplotlib: pip install 'torchcgmm[viz]'.") from exc
    return plt


def plot_bic(rows: list[dict], path: Path) -> Path:
    """Fig. 4.1: BIC against K, one panel per data set."""
    plt = pyplot()
    datasets = sorted({r["dataset"] for r in rows})
    columns = 4
    fig, axes = plt.subplots(math.ceil(len(datasets) / columns), columns, figsize=(4 * columns, 3 * math.ceil(len(datasets) / columns)), squeeze=False)
    for ax, dataset in zip(axes.flat, datasets):
        for model in sorted({r["model"] for r in rows}):
            points = sorted((r["K"], r["bic"]) for r in rows if r["dataset"] == dataset and r["model"] == model)
            if points:
                ax.plot(*zip(*points), marker="o", label=model)
        ax.set_title(dataset)
        ax.set_xlabel("K")
        ax.set_ylabel("BIC")
    for ax in list(axes.flat)[len(datasets):]:
        ax.axis("off")
    axes.flat[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_convergence(rows: list[dict], path: Path) -> Path:
    """Fig. 4.4: mean log-likelihood against iteration for each model at its best K."""
    plt = pyplot()
    best = best_rows(rows)
    datasets = sorted({d for d, _ in best})
    columns = 4
    fig, axes = plt.subplots(math.ceil(len(datasets) / columns), columns, figsize=(4 * columns, 3 * math.ceil(len(datasets) / columns)), squeeze=False)
    for ax, dataset in zip(axes.flat, datasets):
        for (d, model), row in sorted(best.items()):
            if d == dataset:
                ax.plot(range(len(row["lower_bounds"])), row["lower_bounds"], label=f"{model} (K={row['K']})")
        ax.set_title(dataset)
        ax.set_xlabel("iteration")
        ax.set_ylabel("mean log-likelihood")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(datasets):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_fuzziness(fuzziness: dict, path: Path) -> Path:
    """Fig. 4.5: CGMM convergence for each fuzziness."""
    plt = pyplot()
    fig, axes = plt.subplots(1, max(len(fuzziness), 1), figsize=(5 * max(len(fuzziness), 1), 3.5), squeeze=False)
    for ax, (dataset, runs) in zip(axes.flat, fuzziness.items()):
        for label, run in runs.items():
            ax.plot(range(len(run["trace"])), run["trace"], label=f"m={label}" if label != "posterior" else label)
        ax.set_title(f"CGMM on {dataset}")
        ax.set_xlabel("iteration")
        ax.set_ylabel("mean log-likelihood")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def summary_markdown(rows: list[dict], fuzziness: dict, verdicts: dict, figures: dict, command: str) -> str:
    """``docs/results/density.md``: which claims held, with numbers."""
    best = best_rows(rows)
    models = [m for m in ("GMM", "FGMM", "FE", "EO") if any(r["model"] == m for r in rows)]
    lines = [
        "# Density fitting (thesis Ch. 4): what held",
        "",
        f"Produced by `{command}`. FE = CGMM full EM, EO = CGMM EM + optimisation (both with the "
        "profile frame update), FGMM = the reconstructed Ju & Liu baseline.",
        "",
        "## Best BIC per data set (K at the minimum)",
        "",
        "| data set | " + " | ".join(models) + " |",
        "| --- | " + " | ".join("---" for _ in models) + " |",
    ]
    for dataset in sorted({d for d, _ in best}):
        cells = []
        for model in models:
            row = best.get((dataset, model))
            cells.append("–" if row is None else f"{row['bic']:.0f} (K={row['K']})")
        lines.append(f"| {dataset} | " + " | ".join(cells) + " |")
    lines += ["", "## Claim 1: CGMM BIC below GMM and FGMM at low K (K ≤ 4)", "",
              "| data set | curved/structured | held | margin (best flat − best CGMM) per K |", "| --- | --- | --- | --- |"]
    for dataset, verdict in verdicts["bic"].items():
        margins = ", ".join(f"K={k}: {m:+.0f}" for k, m in verdict["margin_per_K"].items())
        lines.append(f"| {dataset} | {'yes' if verdict['curved_or_structured'] else 'no'} | "
                     f"{'**held**' if verdict['held'] else 'not held'} | {margins} |")
    lines += ["", "## Claim 2: fuzziness near 1 converges in fewer iterations than the posterior", "",
              "Iterations to reach 99 % of the run's own log-likelihood gain (CGMM FE at the data set's best FE K).", "",
              "| data set | m | iterations (m) | iterations (posterior) | final LL (m) | final LL (posterior) | held |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for dataset, verdict in verdicts["fuzziness"].items():
        lines.append(f"| {dataset} | {verdict['m']:g} | {verdict['iterations_m']} | {verdict['iterations_posterior']} | "
                     f"{verdict['final_m']:.4f} | {verdict['final_posterior']:.4f} | "
                     f"{'**held**' if verdict['held'] else 'not held'} |")
    lines += ["", "All fuzziness values:", ""]
    for dataset, runs in fuzziness.items():
        parts = ", ".join(f"{label}: {run['iterations_to_99']} it. → {run['final']:.4f}" for label, run in runs.items())
        lines.append(f"- {dataset}: {parts}")
    lines += [
        "",
        "## Caveats",
        "",
        "- 'R' is five exact planes (z ∈ {0, 2, 4, 6, 8}): a component can collapse onto one plane, its",
        "  variance floored at `reg_covar`, and the likelihood then rewards the spike. Sharp BIC drops on",
        "  'R' (e.g. FE at K = 3) are such collapses, not better models. The sensory stand-ins hold",
        "  recorded grid values (diabetes's sex column takes 2); they are dequantized",
        "  (`torchcgmm.datasets.dequantize`) so that no component can collapse onto a grid value.",
        "- The FGMM's curved density omits the Jacobian of its (arc length, distance) coordinates; on the",
        "  glyph 'O' at K = 2 its fitted density still integrates to 1.000 on a grid (the Jacobian",
        "  `1 − κ l_2` averages out), so its win there is genuine: arc-length coordinates follow the",
        "  two semicircles better than a parabolic bend.",
        "- m > 2 (fuzzier than the posterior) maximises the fuzzy objective, not the likelihood: its",
        "  log-likelihood falls after the first iterations; \"iterations to 99 %\" is then fast but to a",
        "  worse value (see the final LL).",
        "- One initialisation per fit (`n_init=1`); CGMM contains the GMM (a = 0), so a CGMM BIC above",
        "  the GMM's by more than the curvature penalty `K (d − 1) ln N` is a local optimum.",
    ]
    lines += ["", "## Figures", ""]
    for title, path in figures.items():
        lines.append(f"![{title}](../figures/{Path(path).name})")
    return "\n".join(lines) + "\n"
