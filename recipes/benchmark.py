"""The performance benchmark: every speed claim measured side by side in one run.

    python recipes/benchmark.py                  # full grid, writes docs/performance.md's table
    python recipes/benchmark.py preset=quick     # small sizes, a minute

Measures, on this machine and in this process: one EM iteration of torchcgmm's GaussianMixture
against scikit-learn's at N ∈ {1e4, 1e5, 1e6}, d ∈ {3, 10}, K ∈ {6, 16}, next to the flop-bound
and bandwidth-bound limits of the iteration (peak GEMM rate and copy bandwidth measured here);
CGMM (both frame updates) against torchcgmm's GMM; CGMR against the gmr package; partial_fit
throughput; batched IK against a per-pose loop. Writes ``benchmark.json`` to the run directory and
the tables into ``docs/performance.md`` (between the ``benchmark`` markers).
"""

from __future__ import annotations

import importlib.util
import json
import logging
import time
from contextlib import contextmanager
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf
from sklearn.mixture import GaussianMixture as SklearnGaussianMixture
from tqdm import tqdm

from torchcgmm import CurvedGaussianMixture, GaussianMixture
from torchcgmm.apps.configs import PRIMARY, BenchmarkPreset, command_line, register
from torchcgmm.evaluation import (
    em_flops_per_iteration,
    paired_seconds_per_em_iteration,
    seconds_per_em_iteration,
    seconds_per_fit,
)
from torchcgmm.kernels import SampleFrameStatistics

log = logging.getLogger("benchmark")
ROOT = Path(__file__).resolve().parent
QUICK = {"em": {"n_samples": [10000, 50000], "n_features": [3, 10], "n_components": [6], "cgmm_max_samples": 50000,
                "repeats": 1, "short_iterations": 1, "long_iterations": 3, "small_long_iterations": 6}, "ik": {"n_trajectories": 4, "n_steps": 60, "with_pytorch_kinematics": False},
         "online": {"sequential_samples": 500, "per_call_samples": 200, "minibatch_samples": [20000], "timing_repeats": 1}, "regression": {"repeats": 2},
         "whole_fit": {"n_samples": 20000, "repeats": 1}, "curved_fit": {"n_samples": 20000, "flat_components": [16, 64]}}


def _recipe(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _recipe_config(name: str, overrides: DictConfig) -> DictConfig:
    """Another recipe's config, typed by its schema, with this run's sizes on top."""
    own = OmegaConf.load(ROOT.parent / "torchcgmm" / "conf" / f"{name}.yaml")
    own.pop("defaults")
    return OmegaConf.merge(OmegaConf.structured(PRIMARY[name]), own, OmegaConf.to_container(overrides))


def machine_limits() -> dict:
    """Peak float64 GEMM rate and copy bandwidth of this machine, measured now."""
    a = torch.randn(1500, 1500, dtype=torch.float64)
    a @ a
    start = time.perf_counter()
    for _ in range(3):
        a @ a
    gflops = 3 * 2 * 1500**3 / (time.perf_counter() - start) / 1e9
    big = torch.empty(16_000_000, dtype=torch.float64).normal_()
    out = torch.empty_like(big)
    out.copy_(big)
    start = time.perf_counter()
    for _ in range(3):
        out.copy_(big)
    bandwidth = 3 * 2 * big.numel() * 8 / (time.perf_counter() - start) / 1e9  # read + write
    return {"peak_gemm_gflops": gflops, "copy_bandwidth_gb_per_s": bandwidth}


def em_bytes_per_iteration(n_samples: int, n_features: int, n_components: int) -> float:
    """Memory traffic of one iteration on the quadratic features: the (N, width) features read
    twice (E- and M-step GEMMs) and the (N, K) memberships written and read twice."""
    width = n_features + n_features * (n_features + 1) // 2
    return 8.0 * n_samples * (2 * width + 4 * n_components)


@contextmanager
def every_step_searched():
    """The update before the settled-frame schedule, for the "before" columns: on the samples every
    step above rounding is line-searched (``CurvedGaussianMixture(frame_search_interval=1)`` makes
    every M-step search)."""
    saved = SampleFrameStatistics.step_noise_share
    SampleFrameStatistics.step_noise_share = 0.0
    try:
        yield
    finally:
        SampleFrameStatistics.step_noise_share = saved


def before_estimator(n_components: int) -> CurvedGaussianMixture:
    return CurvedGaussianMixture(n_components, frame_search_interval=1, n_iter_no_change=None, random_state=0)


def make_data(n_samples, n_features, n_components, seed):
    rng = np.random.default_rng(seed)
    centers = rng.normal(scale=4.0, size=(n_components, n_features))
    return centers[rng.integers(0, n_components, size=n_samples)] + rng.normal(size=(n_samples, n_features))


def make_curved_data(n_samples, n_features, n_components, seed):
    """Curved components: random centres and frames, a long principal axis (variance 1) bent along
    the second (curvature 0.3–0.8), thin other axes (variance 0.02); rows shuffled.

    One parabola per component, as the thesis's curved clusters. The library's
    ``torchcgmm.datasets.make_gaussian_data(curved=True)`` bends every non-principal axis instead;
    docs/performance.md reports the curved model on both."""
    from scipy.stats import special_ortho_group

    from torchcgmm.datasets import sample_curved_mixture

    rng = np.random.default_rng(seed)
    centers = rng.normal(scale=3.0, size=(n_components, n_features))
    rotations = np.stack([special_ortho_group.rvs(n_features, random_state=seed * 100 + k) for k in range(n_components)])
    variances = np.tile(np.r_[1.0, np.full(n_features - 1, 0.02)], (n_components, 1))
    curvatures = np.zeros((n_components, n_features))
    curvatures[:, 1] = rng.uniform(0.3, 0.8, size=n_components)
    X, _ = sample_curved_mixture(np.full(n_components, 1.0 / n_components), centers, rotations, variances, curvatures,
                                 n_samples, random_state=seed)
    return X[rng.permutation(n_samples)]


def em_grid(cfg, limits) -> list:
    rows = []
    grid = [(n, d, k) for n in cfg.n_samples for d in cfg.n_features for k in cfg.n_components]
    # Warm up the thread pool and allocator, so that the first timed row is not the slowest.
    GaussianMixture(2, random_state=0, max_iter=5).fit(make_data(20000, 3, 2, 1))
    for n, d, k in tqdm(grid, desc="EM grid"):
        # Small fits take a few ms: more iterations, so that their difference is far above the timer's noise.
        long = cfg.small_long_iterations if n <= cfg.small_samples else cfg.long_iterations
        timing = dict(short=cfg.short_iterations, long=long,
                      repeats=cfg.large_repeats if n >= cfg.large_samples else cfg.repeats)
        X = make_data(n, d, k, 0)
        # scikit-learn on its own: interleaved, NumPy's BLAS threads still spinning after its fits
        # slowed our GMM's next ones 3.7× (docs/performance.md, "How the table measures").
        sklearn = seconds_per_em_iteration(SklearnGaussianMixture(k, random_state=0), X, **timing)
        estimators, contexts = {"gmm": GaussianMixture(k, random_state=0)}, {}
        if n <= cfg.cgmm_max_samples:
            estimators["cgmm_thesis"] = CurvedGaussianMixture(k, frame_update="thesis", n_iter_no_change=None,
                                                              random_state=0)
            estimators["cgmm_profile"] = CurvedGaussianMixture(k, n_iter_no_change=None, random_state=0)
            # The Newton search on both statistics, and the update before them (L-BFGS on a ≤ 8192-row
            # subsample), side by side.
            for key, statistics in (("cgmm_moments", "moments"), ("cgmm_samples", "samples"),
                                    ("cgmm_subsample", "subsample")):
                estimators[key] = CurvedGaussianMixture(k, n_iter_no_change=None, frame_statistics=statistics,
                                                        random_state=0)
            estimators["cgmm_every_step"], contexts["cgmm_every_step"] = before_estimator(k), every_step_searched
        # The torchcgmm estimators' timed fits interleaved: a slow phase of the machine falls on all of them.
        row = {"n_samples": n, "n_features": d, "n_components": k, "sklearn": sklearn,
               **paired_seconds_per_em_iteration(estimators, X, contexts=contexts, **timing)}
        row["flop_bound"] = em_flops_per_iteration(n, d, k) / (limits["peak_gemm_gflops"] * 1e9)
        row["bandwidth_bound"] = em_bytes_per_iteration(n, d, k) / (limits["copy_bandwidth_gb_per_s"] * 1e9)
        rows.append(row)
    return rows


def whole_fits(cfg) -> dict:
    """Whole fits from scratch (k-means, EM, the kept statistics) of scikit-learn's GMM, ours and the CGMM."""
    X = make_data(cfg.n_samples, cfg.n_features, cfg.n_components, 0)
    k = cfg.n_components
    fits = {"sklearn": SklearnGaussianMixture(k, random_state=0), "gmm": GaussianMixture(k, random_state=0),
            "cgmm": CurvedGaussianMixture(k, random_state=0)}
    results = {name: seconds_per_fit(estimator, X, cfg.repeats)._asdict() for name, estimator in fits.items()}
    with every_step_searched():
        results["cgmm_every_step"] = seconds_per_fit(CurvedGaussianMixture(k, frame_search_interval=1, random_state=0),
                                                     X, cfg.repeats)._asdict()
    return {"n_samples": cfg.n_samples, "n_features": cfg.n_features, "n_components": k, "repeats": cfg.repeats,
            "fits": results}


def curved_whole_fits(cfg) -> dict:
    """Whole fits from scratch on curved components: the CGMM at their number, the GMM at each of
    ``cfg.flat_components`` (how many flat components match the curved model's fit, and at what cost)."""
    X = make_curved_data(cfg.n_samples, cfg.n_features, cfg.n_components, 5)
    fits = {"cgmm": seconds_per_fit(CurvedGaussianMixture(cfg.n_components, random_state=0), X, cfg.repeats)._asdict()}
    for k in cfg.flat_components:
        fits[f"gmm_{k}"] = seconds_per_fit(GaussianMixture(k, random_state=0), X, cfg.repeats)._asdict()
    # One EM iteration at the components' number, as the grid measures it (on curved data every
    # M-step's frame search is worth its passes).
    iteration = paired_seconds_per_em_iteration(
        {"cgmm": CurvedGaussianMixture(cfg.n_components, n_iter_no_change=None, random_state=0),
         "gmm": GaussianMixture(cfg.n_components, random_state=0)}, X)
    return {"n_samples": cfg.n_samples, "n_features": cfg.n_features, "n_components": cfg.n_components,
            "flat_components": list(cfg.flat_components), "repeats": cfg.repeats, "fits": fits,
            "seconds_per_iteration": iteration}


def run(cfg: DictConfig, output_dir: Path) -> dict:
    if cfg.preset == BenchmarkPreset.quick:  # the schema allows full or quick
        cfg = OmegaConf.merge(cfg, QUICK)
    results = {"machine": machine_limits(), "torch": torch.__version__, "threads": torch.get_num_threads()}
    results["em"] = em_grid(cfg.em, results["machine"])
    results["whole_fit"] = whole_fits(cfg.whole_fit)
    results["curved_fit"] = curved_whole_fits(cfg.curved_fit)
    regression_cfg = _recipe_config("regression_speed", cfg.regression)
    results["regression"] = _recipe("regression_speed").run(regression_cfg)
    online_cfg = _recipe_config("benchmark_online", cfg.online)
    results["online"] = _recipe("benchmark_online").run(online_cfg)
    from torchcgmm.experiments.robot import ik_benchmark

    results["ik"] = ik_benchmark(cfg.ik.n_trajectories, cfg.ik.n_steps, cfg.random_state, cfg.ik.with_pytorch_kinematics)
    output_dir.mkdir(parents=True, exist_ok=True)
    (output_dir / "benchmark.json").write_text(json.dumps(results, indent=2, default=float))
    return results


def tables(results: dict, command: str) -> str:
    m = results["machine"]
    lines = [f"Produced by `{command}` (torch {results['torch']}, {results['threads']} threads; this machine: "
             f"peak float64 GEMM {m['peak_gemm_gflops']:.1f} GFLOP/s, copy bandwidth {m['copy_bandwidth_gb_per_s']:.1f} GB/s).",
             "", "One EM iteration (ms). *flop bound*: the iteration's GEMM flops at the peak GEMM rate; *bandwidth "
             "bound*: its memory traffic (features read twice, memberships) at the copy bandwidth.", "",
             "| N | d | K | scikit-learn | torchcgmm GMM | sk / GMM | flop bound | bandwidth bound | CGMM thesis / GMM "
             "| CGMM profile (default) / GMM | profile on moments / GMM | profile on samples / GMM "
             "| before: every M-step searched / GMM | before that: L-BFGS on a subsample / GMM |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in results["em"]:
        ratio = lambda key: f"{r[key] / r['gmm']:.2f}×" if key in r else "—"  # noqa: E731
        lines.append(f"| {r['n_samples']:,} | {r['n_features']} | {r['n_components']} | {1e3 * r['sklearn']:.2f} | "
                     f"{1e3 * r['gmm']:.2f} | **{r['sklearn'] / r['gmm']:.1f}×** | {1e3 * r['flop_bound']:.2f} | "
                     f"{1e3 * r['bandwidth_bound']:.2f} | {ratio('cgmm_thesis')} | **{ratio('cgmm_profile')}** | "
                     f"{ratio('cgmm_moments')} | {ratio('cgmm_samples')} | {ratio('cgmm_every_step')} | "
                     f"{ratio('cgmm_subsample')} |")
    whole = results["whole_fit"]
    fits = whole["fits"]
    lines += ["", f"Whole fits from scratch at {whole['n_samples']:,} × {whole['n_features']}, K = {whole['n_components']} "
              "(k-means, EM to the default tol, the kept statistics; best of "
              f"{whole['repeats']}): " + ", ".join(
                  f"{name} {fit['seconds']:.2f} s ({fit['n_iter']} iterations, log-likelihood {fit['mean_log_likelihood']:.4f})"
                  for name, fit in (("scikit-learn", fits["sklearn"]), ("torchcgmm GMM", fits["gmm"]),
                                    ("CGMM", fits["cgmm"]), ("CGMM before (every M-step searched)",
                                                             fits["cgmm_every_step"]))),
              f"CGMM / scikit-learn = {fits['cgmm']['seconds'] / fits['sklearn']['seconds']:.2f}×, "
              f"CGMM / torchcgmm GMM = {fits['cgmm']['seconds'] / fits['gmm']['seconds']:.2f}×, "
              f"CGMM before / torchcgmm GMM = {fits['cgmm_every_step']['seconds'] / fits['gmm']['seconds']:.2f}×"]
    curved = results["curved_fit"]
    cgmm = curved["fits"]["cgmm"]
    lines += ["", f"Whole fits from scratch on {curved['n_components']} curved components, {curved['n_samples']:,} × "
              f"{curved['n_features']} (best of {curved['repeats']}): CGMM K = {curved['n_components']} {cgmm['seconds']:.2f} s "
              f"({cgmm['n_iter']} iterations, log-likelihood {cgmm['mean_log_likelihood']:.4f}, BIC {cgmm['bic']:,.0f}); "
              + "; ".join(f"torchcgmm GMM K = {k} {fit['seconds']:.2f} s ({fit['n_iter']} iterations, log-likelihood "
                          f"{fit['mean_log_likelihood']:.4f}, BIC {fit['bic']:,.0f}, {fit['seconds'] / cgmm['seconds']:.2f}× the CGMM's time)"
                          for k, fit in ((k, curved["fits"][f"gmm_{k}"]) for k in curved["flat_components"])),
              "One EM iteration there: CGMM {:.1f} ms, torchcgmm GMM {:.1f} ms, CGMM / GMM = {:.2f}×".format(
                  1e3 * curved["seconds_per_iteration"]["cgmm"], 1e3 * curved["seconds_per_iteration"]["gmm"],
                  curved["seconds_per_iteration"]["cgmm"] / curved["seconds_per_iteration"]["gmm"])]
    seconds = results["regression"]["seconds"]
    names = list(seconds)
    lines += ["", "Regression, 1000 queries (ms): " + ", ".join(f"{n} {1e3 * seconds[n]:.2f}" for n in names)]
    if "gmr package GMR" in seconds:
        lines.append(", ".join(f"{n} / gmr package = {seconds[n] / seconds['gmr package GMR']:.2f}×"
                               for n in names if n != "gmr package GMR"))
    lines += [""] + _recipe("regression_speed").lasa_lines(results["regression"]["lasa"])
    online = results["online"]
    rates = ", ".join(f"{rate:,.0f} samples/s after {n:,} samples (peak RSS {peak:.0f} MiB)" for rate, n, peak in
                      zip(online["minibatch_samples_per_second"], online["samples_streamed"], online["peak_rss_mib"]))
    lines += ["", f"partial_fit (CGMM, d = {online['n_features']}, K = {online['n_components']}): sequential "
              f"{online['sequential_samples_per_second']:,.0f} samples/s; one sample per call "
              f"{online['per_call_samples_per_second']['cgmm']:,.0f} samples/s (torchcgmm GMM "
              f"{online['per_call_samples_per_second']['gmm']:,.0f}); mini-batch {online['minibatch_size']}: {rates}; "
              f"state kept {online['state_bytes']:,} bytes."]
    lines += ["", f"IK, {results['ik']['n_trajectories']} trajectories × {results['ik']['n_steps']} steps:", "",
              "| solver | s | × per-pose loop | max p_E error (mm) |", "| --- | --- | --- | --- |"]
    for name, row in results["ik"]["rows"].items():
        lines.append(f"| {name} | {row['seconds']:.2f} | {row['speedup_vs_per_pose_loop']:.1f} | {row['max_position_error_mm']:.2g} |")
    return "\n".join(lines)


def write_docs(results: dict, docs_dir: Path, command: str) -> Path:
    path = docs_dir / "performance.md"
    text = path.read_text()
    start, end = "<!-- benchmark:start -->", "<!-- benchmark:end -->"
    block = f"{start}\n{tables(results, command)}\n{end}"
    if start in text and end in text:
        text = text[: text.index(start)] + block + text[text.index(end) + len(end):]
    else:
        text = text.rstrip() + "\n\n## The benchmark recipe\n\n" + block + "\n"
    path.write_text(text)
    return path


register()  # the config schemas (torchcgmm/apps/configs.py)


@hydra.main(version_base=None, config_path="../torchcgmm/conf", config_name="benchmark")
def main(cfg: DictConfig) -> None:
    command = command_line("benchmark")
    results = run(cfg, Path(HydraConfig.get().runtime.output_dir))
    print(tables(results, command))
    if cfg.write_docs:
        print(f"\nwrote {write_docs(results, Path(to_absolute_path(cfg.docs_dir)), command)}")


if __name__ == "__main__":
    main()
