"""Thesis Ch. 5 online-learning experiments: RL curves, likelihood tables, storage.

Batch fit on the history, then sample-by-sample ``partial_fit`` with the new data, recording
RL(X_new), RL(X_his) and RL(X_all) (Eq. 5.11) along the way (Figs. 5.4–5.5) and
L(Θ_his), L(Θ_M), L(Θ_all) on X_new at the end (Tables 5.1–5.3).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import NamedTuple

import numpy as np
from sklearn.base import clone

from .._arrays import tensor_view
from ..datasets import load_density_dataset
from ..evaluation import relative_log_likelihood
from .density import fit_quietly, pyplot


def split(name: str, new_fraction: float = 0.3, random_state: int = 0):
    """History and new data: glyphs and the spring use their bold variants' added points as the
    new data; other sets a seeded random split.

    Returns
    -------
    X_history, X_new : ndarray
    """
    X, is_new = load_density_dataset(name, bold=True)
    if not is_new.any():
        order = np.random.default_rng(random_state).permutation(len(X))
        n_new = int(round(new_fraction * len(X)))
        is_new = np.zeros(len(X), dtype=bool)
        is_new[order[:n_new]] = True
    return X[~is_new], X[is_new]


@tensor_view
def model_bytes(model) -> int:
    """Bytes the incremental model keeps: parameters plus incremental statistics."""
    return int(sum(getattr(model, name).element_size() * getattr(model, name).numel()
                   for name in model._parameter_names + model._statistic_names))


def online_run(model, X_history, X_new, record_every: int = 10) -> dict:
    """Fit on the history, absorb X_new sample by sample, record RL curves and final tables.

    Besides Θ_all (a batch fit from its own initialisation, the thesis's reference), the batch EM on
    all the data started from Θ_his is fitted too: ``final_rl_warm_refit`` is RL(X_new) against it,
    the optimum an incremental EM that starts from Θ_his can be compared with when the data's
    likelihood has several basins.
    """
    X_all = np.concatenate([X_history, X_new])
    history_model, _ = fit_quietly(clone(model), X_history)
    full_model, _ = fit_quietly(clone(model), X_all)
    warm_refit, _ = fit_quietly(copy.deepcopy(history_model).set_params(warm_start=True), X_all)
    online = copy.deepcopy(history_model)
    steps, curves = [0], {"new": [0.0], "history": [0.0], "all": [0.0]}
    targets = {"new": X_new, "history": X_history, "all": X_all}
    for start in range(0, len(X_new), record_every):
        online.partial_fit(X_new[start:start + record_every])
        steps.append(min(start + record_every, len(X_new)))
        for key, X in targets.items():
            curves[key].append(relative_log_likelihood(online, history_model, full_model, X))
    table = {
        "L_history_on_new": history_model.score(X_new),
        "L_online_on_new": online.score(X_new),
        "L_all_on_new": full_model.score(X_new),
        "L_history_on_history": history_model.score(X_history),
        "L_online_on_history": online.score(X_history),
        "L_all_on_history": full_model.score(X_history),
        "L_warm_refit_on_history": warm_refit.score(X_history),
    }
    return {
        "steps": steps, "rl": curves, "table": table,
        "final_rl": {key: values[-1] for key, values in curves.items()},
        "final_rl_warm_refit": relative_log_likelihood(online, history_model, warm_refit, X_new),
        "bytes_incremental": model_bytes(online),
        "bytes_batch": int(X_all.nbytes) + model_bytes(full_model),
        "n_history": len(X_history), "n_new": len(X_new),
    }


class SeedSpread(NamedTuple):
    """RL(X_new), the history's change and the levels behind them at the end of :func:`online_run`, one
    value per seed."""

    #: Against Θ_all, the batch fit from its own initialisation (the thesis's RL).
    rl_new: list[float]
    #: Against the batch EM on all the data started from Θ_his.
    rl_new_warm_refit: list[float]
    #: The change of the mean log-likelihood on X_his: Θ_M against Θ_his.
    history_change: list[float]
    #: The same for Θ_all, the batch model the history claim compares with.
    batch_history_change: list[float]
    #: The same for the batch EM on all the data started from Θ_his.
    warm_refit_history_change: list[float]
    #: The levels behind them, in nats per sample: Θ_M's mean log-likelihood on X_new and on X_his,
    #: and Θ_all's, so that models of different kinds compare on the same data.
    online_on_new: list[float]
    online_on_history: list[float]
    batch_on_new: list[float]
    batch_on_history: list[float]


class LevelComparison(NamedTuple):
    """One model's online Θ_M against another model's Θ_M and Θ_all on the same data, over the seeds of
    a seed check: how many seeds it scores higher, and the medians (nats per sample)."""

    dataset: str
    model: str
    other: str
    n_seeds: int
    #: Seeds where ``model``'s Θ_M scores higher than ``other``'s Θ_M: on X_new, on X_his.
    above_online_new: int
    above_online_history: int
    #: Seeds where ``model``'s Θ_M scores higher than ``other``'s batch fit Θ_all: on X_new, on X_his.
    above_batch_new: int
    above_batch_history: int
    #: Medians over the seeds: ``model``'s Θ_M, ``other``'s Θ_M, ``other``'s Θ_all; on X_new, on X_his.
    medians_new: tuple[float, float, float]
    medians_history: tuple[float, float, float]


def _seeds_above(values, others) -> int:
    return sum(value > other for value, other in zip(values, others))


def level_comparisons(spreads: dict) -> list[LevelComparison]:
    """Every pair of models checked on the same data set, compared in absolute terms.

    RL divides by each model's own gain from Θ_his to Θ_all, so a model whose batch fit is much better
    reads a lower RL for the same online model; these levels say which online model a user would
    rather have.

    Parameters
    ----------
    spreads : dict
        ``{(dataset, model): SeedSpread}`` from :func:`seed_spread`, the same seeds for every model.

    Returns
    -------
    list of LevelComparison
        For each data set, each ordered pair of its models (``model`` before ``other`` in sorted order).
    """
    comparisons = []
    datasets = sorted({dataset for dataset, _ in spreads})
    for dataset in datasets:
        models = sorted(model for d, model in spreads if d == dataset)
        for index, model in enumerate(models):
            for other in models[index + 1:]:
                mine, theirs = spreads[(dataset, model)], spreads[(dataset, other)]
                if len(mine.online_on_new) != len(theirs.online_on_new):
                    raise ValueError(f"the seed check on {dataset!r} ran {len(mine.online_on_new)} seeds for {model} and "
                                     f"{len(theirs.online_on_new)} for {other}: compare models over the same seeds")
                comparisons.append(LevelComparison(
                    dataset, model, other, len(mine.online_on_new),
                    _seeds_above(mine.online_on_new, theirs.online_on_new),
                    _seeds_above(mine.online_on_history, theirs.online_on_history),
                    _seeds_above(mine.online_on_new, theirs.batch_on_new),
                    _seeds_above(mine.online_on_history, theirs.batch_on_history),
                    tuple(float(np.median(v)) for v in (mine.online_on_new, theirs.online_on_new, theirs.batch_on_new)),
                    tuple(float(np.median(v)) for v in (mine.online_on_history, theirs.online_on_history,
                                                        theirs.batch_on_history))))
    return comparisons


def seed_spread(model, X_history, X_new, seeds, record_every: int = 10) -> SeedSpread:
    """RL(X_new) and the history's change at the end of :func:`online_run` for each seed (the
    history, batch and online models all fitted with ``random_state=seed``): how much a verdict
    depends on the initialisation."""
    runs = [online_run(clone(model).set_params(random_state=int(seed)), X_history, X_new, record_every)
            for seed in seeds]
    tables = [run["table"] for run in runs]
    return SeedSpread([run["final_rl"]["new"] for run in runs], [run["final_rl_warm_refit"] for run in runs],
                      [t["L_online_on_history"] - t["L_history_on_history"] for t in tables],
                      [t["L_all_on_history"] - t["L_history_on_history"] for t in tables],
                      [t["L_warm_refit_on_history"] - t["L_history_on_history"] for t in tables],
                      [t["L_online_on_new"] for t in tables], [t["L_online_on_history"] for t in tables],
                      [t["L_all_on_new"] for t in tables], [t["L_all_on_history"] for t in tables])


def claims(results: dict) -> dict:
    """RL(X_new) ≥ 0.9 on glyph data and > 0.5 on the sensory stand-ins after all new data; and
    the history kept: the online model's mean log-likelihood on X_his is within 0.1 nats per
    sample of the batch model's (which must also give up some of the history to cover X_new)."""
    verdicts = {}
    for (dataset, model, fuzziness), run in results.items():
        threshold = rl_threshold(dataset)
        table = run["table"]
        change = table["L_online_on_history"] - table["L_history_on_history"]
        batch_change = table["L_all_on_history"] - table["L_history_on_history"]
        verdicts[f"{dataset}/{model}/{fuzziness}"] = {
            "rl_new": run["final_rl"]["new"], "threshold": threshold,
            "rl_new_held": bool(run["final_rl"]["new"] >= threshold),
            "history_change": change, "batch_history_change": batch_change,
            "history_held": history_held(change, batch_change),
            # The levels behind the changes: a model that fits its history closer starts higher and has more to give up.
            "history_levels": {"history": table["L_history_on_history"], "online": table["L_online_on_history"],
                               "batch": table["L_all_on_history"], "warm_refit": table["L_warm_refit_on_history"]},
        }
    return verdicts


def rl_threshold(dataset: str) -> float:
    """The RL(X_new) a run must reach: 0.9 on glyph data, 0.5 on the sensory stand-ins."""
    return 0.9 if dataset.startswith("glyph") else 0.5


def history_held(change: float, batch_change: float, margin: float = 0.1) -> bool:
    """The history claim: the online model gives up at most ``margin`` nats per sample of X_his more
    than the batch model does."""
    return bool(change >= batch_change - margin)


def plot_rl(results: dict, path: Path) -> Path:
    """Figs. 5.4–5.5: RL(X_new), RL(X_his), RL(X_all) against the number of new samples."""
    plt = pyplot()
    datasets = sorted({d for d, _, _ in results})
    keys = ("new", "history", "all")
    fig, axes = plt.subplots(len(datasets), 3, figsize=(12, 2.6 * len(datasets)), squeeze=False)
    for row, dataset in enumerate(datasets):
        for column, key in enumerate(keys):
            ax = axes[row, column]
            for (d, model, fuzziness), run in sorted(results.items()):
                if d == dataset:
                    ax.plot(run["steps"], run["rl"][key], label=f"{model} {fuzziness}")
            ax.set_title(f"{dataset}: RL(X_{key})", fontsize=9)
            ax.set_xlabel("new samples absorbed")
            ax.axhline(1.0, color="grey", lw=0.5)
        axes[row, 0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def seed_markdown(spreads: dict, thresholds: dict) -> list[str]:
    """The seed-check section: RL(X_new) per seed, its median and how many seeds reach the threshold."""
    if not spreads:
        return []
    lines = ["", "## Seed dependence", "",
             "RL(X_new) with posterior memberships at seeds 0, 1, …: the history, batch and online models all "
             "fitted with that seed. *Against Θ_all*: the thesis's RL, whose batch fit starts from its own "
             "initialisation; *against the warm refit*: RL with the batch EM on all the data started from Θ_his "
             "in its place, the optimum an incremental EM from Θ_his can reach where the likelihood has several "
             "basins.", "",
             "| data set | model | reference | RL(X_new) per seed | median | seeds ≥ threshold |",
             "| --- | --- | --- | --- | --- | --- |"]
    for (dataset, model), check in sorted(spreads.items()):
        threshold = thresholds.get(dataset, rl_threshold(dataset))
        for reference, values in (("Θ_all", check.rl_new), ("warm refit", check.rl_new_warm_refit)):
            lines.append(f"| {dataset} | {model} | {reference} | {', '.join(f'{v:.2f}' for v in values)} | "
                         f"{np.median(values):.3f} | {sum(v >= threshold for v in values)}/{len(values)} (≥ {threshold}) |")
    lines += ["", "The history claim at the same seeds: the change of the mean log-likelihood on X_his (nats per "
              "sample) of Θ_M, of the warm refit and of Θ_all, each against Θ_his; and the seeds where Θ_M gives up "
              "at most 0.1 more than the warm refit, and than Θ_all (the claim above).", "",
              "| data set | model | ΔL on X_his per seed: Θ_M / warm refit / Θ_all | held against the warm refit "
              "| held against Θ_all |", "| --- | --- | --- | --- | --- |"]
    for (dataset, model), check in sorted(spreads.items()):
        triples = list(zip(check.history_change, check.warm_refit_history_change, check.batch_history_change))
        lines.append(f"| {dataset} | {model} | {', '.join(f'{a:+.2f} / {w:+.2f} / {b:+.2f}' for a, w, b in triples)} "
                     f"| {sum(history_held(a, w) for a, w, _ in triples)}/{len(triples)} "
                     f"| {sum(history_held(a, b) for a, _, b in triples)}/{len(triples)} |")
    comparisons = level_comparisons(spreads)
    if comparisons:
        lines += ["", "The levels behind these, model against model (RL and ΔL divide or subtract within one model, "
                  "so a model whose batch fit is better reads a lower RL for the same online model): Θ_M's mean "
                  "log-likelihood per sample against the other model's Θ_M and Θ_all at the same seeds, and the "
                  "medians over the seeds.", "",
                  "| data set | model / other | on | seeds above the other's Θ_M | seeds above the other's Θ_all "
                  "| median: Θ_M / other's Θ_M / other's Θ_all |", "| --- | --- | --- | --- | --- | --- |"]
        for c in comparisons:
            for on, online_count, batch_count, medians in (
                    ("X_new", c.above_online_new, c.above_batch_new, c.medians_new),
                    ("X_his", c.above_online_history, c.above_batch_history, c.medians_history)):
                lines.append(f"| {c.dataset} | {c.model} / {c.other} | {on} | {online_count}/{c.n_seeds} "
                             f"| {batch_count}/{c.n_seeds} | {' / '.join(f'{m:.3f}' for m in medians)} |")
    return lines


def summary_markdown(results: dict, verdicts: dict, figure: Path, command: str, seed_spreads: dict | None = None) -> str:
    lines = [
        "# Online learning (thesis Ch. 5): what held", "",
        f"Produced by `{command}`. History: the regular glyph (or spring); new: the points only the bold "
        "variant adds; sensory stand-ins: a seeded 70/30 split. Θ_his is fitted on the history, Θ_all on all "
        "the data (batch), Θ_M is Θ_his after sample-by-sample `partial_fit` on the new data (for the CGMM "
        "the default incremental EM on the kept moment sums, `incremental_update=\"em\"`; for the GMM the direct "
        "update).", "",
        "## RL and likelihood tables (Tables 5.1–5.3: mean log-likelihood per sample on X_new)", "",
        "| data set | model | memberships | N his / M new | L(Θ_his) | L(Θ_M) | L(Θ_all) | RL(X_new) | RL(X_all) | ΔL on X_his: Θ_M / Θ_all | bytes kept (incremental / batch) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for (dataset, model, fuzziness), run in sorted(results.items()):
        t = run["table"]
        lines.append(
            f"| {dataset} | {model} | {fuzziness} | {run['n_history']} / {run['n_new']} | {t['L_history_on_new']:.3f} | "
            f"{t['L_online_on_new']:.3f} | {t['L_all_on_new']:.3f} | {run['final_rl']['new']:.3f} | "
            f"{run['final_rl']['all']:.3f} | {t['L_online_on_history'] - t['L_history_on_history']:+.3f} / "
            f"{t['L_all_on_history'] - t['L_history_on_history']:+.3f} | "
            f"{run['bytes_incremental']} / {run['bytes_batch']} |"
        )
    held = sum(v["rl_new_held"] for v in verdicts.values())
    kept = sum(v["history_held"] for v in verdicts.values())
    lines += [
        "", "## Claims", "",
        f"- RL(X_new) ≥ 0.9 on glyph data and > 0.5 on the sensory stand-ins: held in {held} of {len(verdicts)} runs.",
        f"- The history is kept (the online model's mean log-likelihood on X_his within 0.1 nats per sample of "
        f"the batch model's): held in {kept} of {len(verdicts)} runs.",
        "", "Runs where a claim did not hold:", "",
    ]
    for key, v in verdicts.items():
        if not (v["rl_new_held"] and v["history_held"]):
            levels = v["history_levels"]
            lines.append(f"- {key}: RL(X_new) = {v['rl_new']:.3f} (threshold {v['threshold']}), ΔL on X_his = "
                         f"{v['history_change']:+.3f} (batch model: {v['batch_history_change']:+.3f}); L on X_his: "
                         f"Θ_his {levels['history']:.3f}, Θ_M {levels['online']:.3f}, Θ_all {levels['batch']:.3f}, "
                         f"the batch EM on all the data from Θ_his {levels['warm_refit']:.3f}")
    thresholds = {key.split("/")[0]: v["threshold"] for key, v in verdicts.items()}
    lines += seed_markdown(seed_spreads or {}, thresholds)
    lines += ["", "RL(X_his) is plotted with the thesis's formula; its denominator L(Θ_all|X_his) − L(Θ_his|X_his) is "
              "negative when the history model fits its own data best, so values above 0 there mean likelihood lost on "
              "the history.", "", f"![RL curves](../figures/{figure.name})", ""]
    return "\n".join(lines)

