"""Thesis Ch. 8.3 regression experiments: CGMM-CGMR (each weighting), GMM-GMR, GMM-GPR and the
``gmr`` package's GMR on LASA shapes and synthetic curved trajectories."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
from sklearn.exceptions import ConvergenceWarning

from ..datasets import load_lasa, time_indexed
from ..metrics import root_mean_squared_norm_error
from ..mixture import CurvedGaussianMixture, GaussianMixture, select_n_components
from ..regression import CGMR, GMMGPR, GMR
from .density import pyplot


def synthetic_trajectories(n_demos: int = 7, n_steps: int = 100, random_state: int = 0) -> list[np.ndarray]:
    """Curved 3-D reaching motions with human-like variation (tempo warp, amplitude, noise);
    returns ``(n_steps, 3)`` position arrays (time is added by :func:`time_indexed`)."""
    rng = np.random.default_rng(random_state)
    demos = []
    for _ in range(n_demos):
        u = np.linspace(0, 1, n_steps) ** rng.uniform(0.8, 1.25)  # tempo warp
        scale = rng.uniform(0.9, 1.1)
        path = np.column_stack([np.sin(np.pi * u) * 0.3, 0.5 * u - 0.2 * np.sin(2 * np.pi * u), 0.2 * u ** 2])
        demos.append(scale * path + rng.normal(scale=0.002, size=path.shape))
    return demos


def load_shape(name: str, n_steps: int):
    """Time-indexed demos (t, positions) of a LASA shape or of "synthetic"."""
    demos = synthetic_trajectories(n_steps=n_steps) if name == "synthetic" else load_lasa(name)
    return time_indexed(demos, n_steps)


def methods(K: int, random_state: int = 0) -> dict:
    """The compared regressors at K components."""
    cgmm = CurvedGaussianMixture(K, random_state=random_state)
    gmm = GaussianMixture(K, random_state=random_state)
    return {
        "CGMR-laplace": CGMR(cgmm, weighting="laplace"),
        "CGMR-moments": CGMR(cgmm, weighting="moments"),
        "CGMR-prior": CGMR(cgmm, weighting="prior"),
        "CGMR-thesis": CGMR(cgmm, weighting="thesis"),
        "GMR": GMR(gmm),
        "GMM-GPR": GMMGPR(gmm),
    }


#: The label of the rows whose models have their size chosen by BIC (:func:`evaluate_shape`).
BIC_SIZE = "BIC"


def evaluate_shape(name: str, ks, n_train: int, n_steps: int, random_state: int = 0, use_gmr_package: bool = True,
                   bic_range=None):
    """Errors (√ of Eq. 8.1) on the training and held-out demos for every method and K.

    With ``bic_range = (smallest, largest)`` every method is also evaluated at the size BIC chooses in
    that range (:func:`~torchcgmm.mixture.select_n_components`; the CGMM's for the CGMR weightings, the
    GMM's for GMR, GMM-GPR and the ``gmr`` package), as the main job chooses each skill's size: those
    rows have ``K = BIC_SIZE`` and the chosen size in ``n_components``.
    """
    demos = load_shape(name, n_steps)
    train, test = demos[:n_train], demos[n_train:]
    t = demos[0][:, :1]
    train_targets = np.stack(train)[:, :, 1:]
    test_targets = np.stack(test)[:, :, 1:]
    # The fastest step of any training demo: a reproduction much faster than its data leaves it.
    demo_step = float(np.linalg.norm(np.diff(train_targets, axis=1), axis=-1).max())

    def step_ratio(prediction):
        steps = np.linalg.norm(np.diff(np.asarray(prediction), axis=0), axis=-1)
        return float(steps.max() / demo_step) if demo_step > 0 else 0.0

    def row(K, method, prediction, n_components):
        return {"shape": name, "K": K, "method": method, "n_components": n_components,
                "train": root_mean_squared_norm_error(prediction, train_targets),
                "test": root_mean_squared_norm_error(prediction, test_targets),
                "step_ratio": step_ratio(prediction)}

    sizes = [(K, K, K) for K in ks]
    if bic_range is not None:
        if len(bic_range) != 2 or not 1 <= bic_range[0] <= bic_range[1]:
            raise ValueError(f"bic_range must be [smallest, largest] with 1 ≤ smallest ≤ largest; got {list(bic_range)!r} "
                             "(e.g. bic_range=[2,10], or bic_range=null to skip the BIC-chosen sizes).")
        low, high = bic_range
        joint = np.concatenate(train)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            curved = select_n_components(CurvedGaussianMixture(low, random_state=random_state), joint,
                                         range(low, high + 1)).n_components
            flat = select_n_components(GaussianMixture(low, random_state=random_state), joint,
                                       range(low, high + 1)).n_components
        sizes.append((BIC_SIZE, curved, flat))
    rows = []
    for K, curved_size, flat_size in sizes:
        fitted = {}
        curved_methods = methods(curved_size, random_state)
        for method, model in methods(flat_size, random_state).items():
            if method.startswith("CGMR"):
                model = curved_methods[method]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                if method.startswith("CGMR") and "CGMR" in fitted:
                    # The weighting only enters predict: reuse the fitted CGMM.
                    model = fitted["CGMR"].set_params(weighting=model.weighting)
                else:
                    model.fit(train)
                    fitted.setdefault("CGMR" if method.startswith("CGMR") else method, model)
            rows.append(row(K, method, model.predict(t), curved_size if method.startswith("CGMR") else flat_size))
        if use_gmr_package:
            try:
                from gmr import GMM as PackageGMM
            except ImportError:  # pragma: no cover - gmr is in the test extra
                continue
            reference = PackageGMM(flat_size, random_state=random_state).from_samples(np.concatenate(train))
            rows.append(row(K, "gmr package", reference.predict(np.array([0]), t), flat_size))
    return rows, {"t": t, "train": train, "test": test}


def _size_order(K):
    """Fixed sizes in order, then the BIC-chosen one."""
    return (1, 0) if K == BIC_SIZE else (0, K)


def _size_label(K) -> str:
    return "K by BIC" if K == BIC_SIZE else f"K={K}"


def _sizes_text(ks, at) -> str:
    """``"at K = 4, 5, 6"``, with ``"and <at(BIC_SIZE)>"`` after the fixed sizes where it is among them."""
    fixed = [str(k) for k in ks if k != BIC_SIZE]
    parts = [f"at K = {', '.join(fixed)}"] if fixed else []
    if BIC_SIZE in ks:
        parts.append(at(BIC_SIZE))
    return " and ".join(parts)


def summarise(rows: list[dict]) -> dict:
    """Median held-out error per (method, K), and CGMR-laplace vs GMR per shape."""
    out = {"median_test": {}, "median_train": {}, "wins_vs_gmr": {}, "median_ratio_vs_gmr": {}}
    methods_ = sorted({r["method"] for r in rows})
    ks = sorted({r["K"] for r in rows}, key=_size_order)
    for method in methods_:
        for K in ks:
            test = [r["test"] for r in rows if r["method"] == method and r["K"] == K]
            train = [r["train"] for r in rows if r["method"] == method and r["K"] == K]
            if test:
                out["median_test"][f"{method}|{K}"] = float(np.median(test))
                out["median_train"][f"{method}|{K}"] = float(np.median(train))
    table = {(r["shape"], r["method"], r["K"]): r["test"] for r in rows}
    shapes = sorted({r["shape"] for r in rows})
    for method in [m for m in methods_ if m.startswith("CGMR")]:
        for K in ks:
            wins = sum(table[(s, method, K)] < table[(s, "GMR", K)] for s in shapes if (s, "GMR", K) in table)
            out["wins_vs_gmr"][f"{method}|{K}"] = f"{wins}/{len(shapes)}"
            gmr_median = out["median_test"].get(f"GMR|{K}")
            if gmr_median:
                out["median_ratio_vs_gmr"][f"{method}|{K}"] = out["median_test"][f"{method}|{K}"] / gmr_median
    return out


def plot_medians(rows: list[dict], path: Path) -> Path:
    """Fig. 8.9-like: median held-out error against K for every method."""
    plt = pyplot()
    summary = summarise(rows)["median_test"]
    fig, ax = plt.subplots(figsize=(7, 4))
    for method in sorted({r["method"] for r in rows}):
        points = sorted((int(k.split("|")[1]), v) for k, v in summary.items()
                        if k.split("|")[0] == method and k.split("|")[1] != BIC_SIZE)
        ax.plot(*zip(*points), marker="o", label=method)
    ax.set_xlabel("K")
    ax.set_ylabel("median held-out error (√ Eq. 8.1)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_examples(examples: dict, predictions: dict, path: Path) -> Path:
    """Fig. 8.10/8.11-like: demos and reproductions for a few shapes."""
    plt = pyplot()
    names = list(examples)
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 4), squeeze=False)
    for ax, name in zip(axes.flat, names):
        for demo in examples[name]["train"]:
            ax.plot(demo[:, 1], demo[:, 2], color="0.6", lw=1)
        for demo in examples[name]["test"]:
            ax.plot(demo[:, 1], demo[:, 2], color="0.8", lw=1, ls="--")
        for method, prediction in predictions[name].items():
            ax.plot(prediction[:, 0], prediction[:, 1], lw=2, label=method)
        ax.set_title(name)
        ax.set_aspect("equal")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def summary_markdown(rows, summary, figures, command) -> str:
    ks = sorted({r["K"] for r in rows}, key=_size_order)
    methods_ = sorted({r["method"] for r in rows})
    lines = ["# Regression (thesis Ch. 8.3): what held", "",
             f"Produced by `{command}`. Errors are √ of Eq. 8.1 (a root mean squared norm, mm for LASA) of the "
             "reproduction against the training demos and against held-out demos of the same shape; medians "
             f"over {len({r['shape'] for r in rows})} shapes.", "",
             "## Median held-out error per K", "",
             "| method | " + " | ".join(_size_label(k) for k in ks) + " |", "| --- | " + " | ".join("---" for _ in ks) + " |"]
    for method in methods_:
        cells = [f"{summary['median_test'].get(f'{method}|{k}', math.nan):.3f}" for k in ks]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    lines += ["", "## CGMR against GMR", "", "| weighting | " + " | ".join(_size_label(k) for k in ks) + " |",
              "| --- | " + " | ".join("---" for _ in ks) + " |"]
    for method in [m for m in methods_ if m.startswith("CGMR")]:
        cells = [f"{summary['wins_vs_gmr'].get(f'{method}|{k}', '–')} shapes, median ×"
                 f"{summary['median_ratio_vs_gmr'].get(f'{method}|{k}', math.nan):.2f}" for k in ks]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    k3 = summary["wins_vs_gmr"].get("CGMR-laplace|3")
    worst = max((v for k, v in summary["median_ratio_vs_gmr"].items() if k.startswith("CGMR-laplace")), default=math.nan)
    lines += ["", "## Where CGMR loses, and why", "",
              "Steps faster than the data: shapes whose reproduction moves more than 1.5× the fastest step of "
              "any training demo (the worst ratio in brackets).", "",
              "| method | " + " | ".join(_size_label(k) for k in ks) + " |", "| --- | " + " | ".join("---" for _ in ks) + " |"]
    for method in [m for m in ("CGMR-laplace", "CGMR-moments", "GMR") if m in methods_]:
        cells = []
        for k in ks:
            ratios = {r["shape"]: r["step_ratio"] for r in rows if r["method"] == method and r["K"] == k}
            fast = sorted((s for s, v in ratios.items() if v > 1.5), key=lambda s: -ratios[s])
            cells.append(f"{len(fast)} ({max(ratios.values(), default=math.nan):.1f}×)"
                         + (f": {', '.join(fast[:3])}" if fast else ""))
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    multi = {method: {r["K"]: r["step_ratio"] for r in rows if r["method"] == method and r["shape"] == "Multi_Models_1"}
             for method in ("CGMR-laplace", "CGMR-moments", "GMR")}
    chosen = {(r["shape"], r["method"]): r["n_components"] for r in rows if r["K"] == BIC_SIZE}

    def at(k, method="CGMR-laplace"):
        return (f"at its BIC size (K = {chosen[('Multi_Models_1', method)]})" if k == BIC_SIZE
                else f"at K = {k}")

    fast_ks = [k for k in ks if multi["CGMR-laplace"].get(k, 0.0) > 1.5]
    steps = ", ".join(f"{multi['CGMR-laplace'][k]:.1f}× {at(k)}" for k in ks if k in multi["CGMR-laplace"])
    gmr_steps = ", ".join(f"{multi['GMR'][k]:.1f}×" + (f" {at(k, 'GMR')}" if k == BIC_SIZE else "")
                          for k in ks if k in multi["GMR"])
    large = [k for k in ks if k != BIC_SIZE and k >= 5 and f"CGMR-laplace|{k}" in summary["median_ratio_vs_gmr"]]
    large_ratios = [summary["median_ratio_vs_gmr"][f"CGMR-laplace|{k}"] for k in large]
    large_wins = ", ".join(str(summary["wins_vs_gmr"][f"CGMR-laplace|{k}"]) for k in large)
    lines += ["",
              "- **Several start modes** (Multi_Models_*): every time-indexed regression averages modes the demos "
              "take at the same time, so both references start between them. A CGMM component bent along the "
              "trajectory has a thinner marginal in t at its ends than a Gaussian (its density falls like "
              "exp(−τ⁴) along the parabola), so CGMR's weights move from one mode's components to the other's "
              "within a few steps, and the reference can swing across the gap faster than the data. These "
              "weights are the fitted mixture's exact posterior p(k | t), not an artefact of the Laplace "
              "approximation (docs/design_measurements.md, \"CGMR weighting\"). On "
              f"Multi_Models_1 CGMR's fastest step is {steps} the fastest training demo's (GMR: {gmr_steps}); "
              + (f"above 1.5× {_sizes_text(fast_ks, at)}." if fast_ks else "never above 1.5×.")
              + (f" At the size BIC chooses, GMR steps {multi['GMR'][BIC_SIZE]:.1f}× too: there the fast step "
                 "comes with the size and the several start modes, not with the curvature alone."
                 if multi["GMR"].get(BIC_SIZE, 0.0) > 1.5 else ""),
              ]
    if multi["CGMR-moments"]:
        moment_steps = ", ".join(f"{multi['CGMR-moments'][k]:.1f}×" for k in ks if k in multi["CGMR-moments"])
        moment_ratios = [summary["median_ratio_vs_gmr"].get(f"CGMR-moments|{k}", math.nan) for k in ks]
        laplace_ratios = [summary["median_ratio_vs_gmr"].get(f"CGMR-laplace|{k}", math.nan) for k in ks]
        lines.append(
            "- **Weights from each component's exact mean and covariance** (`weighting=\"moments\"`: a Gaussian "
            "marginal in t, as GMR's, with the curved ridge points kept) move the weights as smoothly as GMR's: "
            f"Multi_Models_1's fastest step is then {moment_steps} the fastest demo's (K = "
            f"{', '.join(str(k) if k != BIC_SIZE else 'its BIC size' for k in ks)}). Their median error against GMR's is "
            f"×{min(moment_ratios):.2f}–{max(moment_ratios):.2f} (Laplace: ×{min(laplace_ratios):.2f}–"
            f"{max(laplace_ratios):.2f}); the Laplace weighting stays the default because on the main job's arm "
            "skills it is the more accurate (docs/design_measurements.md, \"CGMR weighting\").")
    if large:
        lines.append(f"- **At K ≥ 5** CGMR's median is ×{min(large_ratios):.2f}–{max(large_ratios):.2f} GMR's and it "
                     f"wins on {large_wins} shapes (K = {', '.join(str(k) for k in large)})"
                     + (": with enough flat components to tile a LASA curve, the curvature has little left to "
                        "explain." if max(large_ratios) < 1.1 and min(large_ratios) > 0.9 else "."))
    if chosen:
        curved = sorted(v for (shape, method), v in chosen.items() if method == "CGMR-laplace")
        flat = sorted(v for (shape, method), v in chosen.items() if method == "GMR")
        ratio = summary["median_ratio_vs_gmr"].get(f"CGMR-laplace|{BIC_SIZE}", math.nan)
        lines.append(f"- **At the size BIC chooses** (the main job's rule: `select_n_components` over the config's "
                     f"`bic_range`) the CGMM takes K = {curved[0]}–{curved[-1]} (median {curved[len(curved) // 2]}) and the "
                     f"GMM K = {flat[0]}–{flat[-1]} (median {flat[len(flat) // 2]}); CGMR's median held-out error is "
                     f"×{ratio:.2f} GMR's, and it wins on {summary['wins_vs_gmr'].get(f'CGMR-laplace|{BIC_SIZE}')} shapes.")
    lines += [
              "", "## Claims", "",
              f"- At K = 3, CGMM-CGMR (Laplace) has a lower held-out error than GMM-GMR on {k3} shapes.",
              f"- Its median held-out error is at most ×{worst:.3f} GMM-GMR's over all K "
              f"({'held' if worst <= 1.05 else 'not held'}: the claim allows ×1.05).", "", "## Figures", ""]
    for title, path in figures.items():
        lines.append(f"![{title}](../figures/{Path(path).name})")
    return "\n".join(lines) + "\n"
