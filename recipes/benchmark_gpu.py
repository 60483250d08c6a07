"""One-shot GPU benchmark, for machines that have one: the same workloads on CUDA (float32 and
float64) next to the CPU, ratios printed and written to ``benchmark_gpu.json``.

    python recipes/benchmark_gpu.py [--out benchmark_gpu.json] [--quick]

Exits with status 2 and a message when no CUDA device is present. (Not exercised by CI, which has
no GPU; the device-parity tests in tests/test_device_parity.py run on CUDA when one is present.)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np
import torch
from sklearn.exceptions import ConvergenceWarning

from torchcgmm import CGMR, CurvedGaussianMixture, GaussianMixture
from torchcgmm.evaluation import seconds_per_em_iteration


def timed(function, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        torch.cuda.synchronize()
        start = time.perf_counter()
        function()
        torch.cuda.synchronize()
        best = min(best, time.perf_counter() - start)
    return best


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmark_gpu.json")
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    args = parser.parse_args(argv)
    if not torch.cuda.is_available():
        sys.stderr.write("No CUDA device: this benchmark needs a GPU (the CPU numbers come from recipes/benchmark.py).\n")
        return 2
    sizes = [(20000, 10, 16)] if args.quick else [(100000, 10, 16), (1000000, 10, 16)]
    rng = np.random.default_rng(0)
    results = {"device": torch.cuda.get_device_name(0), "em": [], "regression": {}, "ik": {}}
    warnings.simplefilter("ignore", ConvergenceWarning)
    for n, d, k in sizes:
        X = rng.normal(scale=4.0, size=(k, d))[rng.integers(0, k, n)] + rng.normal(size=(n, d))
        row = {"n_samples": n, "n_features": d, "n_components": k,
               "cpu_float64_gmm": seconds_per_em_iteration(GaussianMixture(k, random_state=0), X, repeats=2)}
        for dtype in (torch.float32, torch.float64):
            tensor = torch.as_tensor(X, device="cuda", dtype=dtype)
            name = str(dtype).replace("torch.", "")
            row[f"cuda_{name}_gmm"] = seconds_per_em_iteration(GaussianMixture(k, random_state=0, device="cuda", dtype=dtype),
                                                               tensor, repeats=2)
            row[f"cuda_{name}_cgmm"] = seconds_per_em_iteration(
                CurvedGaussianMixture(k, random_state=0, n_iter_no_change=None, device="cuda", dtype=dtype), tensor, repeats=2)
        results["em"].append(row)
        sys.stdout.write(json.dumps(row) + "\n")
    t = np.linspace(0, 1, 500)
    demos = [np.column_stack([t, np.sin(3 * t) + 0.01 * i, np.cos(2 * t)]) for i in range(5)]
    for device in ("cpu", "cuda"):
        model = CGMR(CurvedGaussianMixture(8, random_state=0, device=device)).fit(demos)
        queries = torch.as_tensor(np.linspace(0, 1, 10000)[:, None], device=device, dtype=model.mixture_.weights_.dtype)
        results["regression"][device] = timed(lambda: model.predict(queries))
    try:
        from torchcgmm.robot import NullSpaceIK, Sawyer, rotation_to_quaternion

        for device in ("cpu", "cuda"):
            robot = Sawyer(device=device)
            q = robot.neutral + 0.3 * torch.sin(torch.linspace(0, 6, 400, device=device, dtype=robot.dtype))[None, :, None]
            q = q.expand(32, 400, 7)
            T, p_w = robot.fk(q)
            targets = (T[..., :3, 3], rotation_to_quaternion(T[..., :3, :3]), p_w)
            start = time.perf_counter()
            NullSpaceIK(robot).solve(*targets, q0=q[:, 0])
            results["ik"][device] = time.perf_counter() - start
    except ImportError:
        results["ik"] = "pytorch-kinematics not installed"
    with open(args.out, "w") as handle:
        json.dump(results, handle, indent=2)
    sys.stdout.write(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
