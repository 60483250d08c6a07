"""A 2-process gloo fit under torchrun equals the single-process fit on the concatenated shards."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from .distributed_cases import CASES, case_data

HERE = Path(__file__).resolve().parent

pytestmark = [pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed is not available"),
              pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")]


@pytest.fixture(scope="module")
def distributed_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("distributed") / "results.npz"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]),
               OMP_NUM_THREADS="1")
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port=29517",
               str(HERE / "distributed_worker.py"), str(out)]
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return dict(np.load(out))


# Measured max |difference|: 1e-14 (GMM), 1e-13 (CGMM full EM with the thesis frame update). The
# profile search on the all-reduced moment sums picks among candidate frames, which amplifies their
# summation-order rounding (1e-16 relative) to 3e-9 on the parameters; em_opt's second phase
# likewise (3e-8). 1e-6 bounds both with room for another machine's rounding.
TOLERANCE = {"cgmm_em_opt": 1e-6, "cgmm_profile": 1e-6, "cgmm_subsampled": 1e-6, "cgmm_standardized": 1e-6,
             "cgmm_samples_paused": 1e-6}


@pytest.mark.parametrize("name", list(CASES))
def test_two_ranks_equal_one_process(distributed_results, name):
    model = CASES[name]().fit(case_data(name))
    tolerance = TOLERANCE.get(name, 1e-10)
    units = ("feature_mean_", "feature_scale_") if hasattr(model, "feature_scale_") else ()
    for attribute in model._parameter_names + ("lower_bound_", "n_iter_", "n_samples_seen_") + units:
        expected = getattr(model, attribute)
        expected = expected.numpy() if isinstance(expected, torch.Tensor) else np.asarray(expected)
        np.testing.assert_allclose(distributed_results[f"{name}/{attribute}"], expected, rtol=0, atol=tolerance,
                                   err_msg=f"{name}.{attribute}")


def test_unsupported_estimator_and_local_fit(distributed_results):
    assert "does not support distributed fitting" in str(distributed_results["fgmm_error"])
    assert ("makes no split_merge moves in a distributed fit (they refit components on their samples on one "
            "process); set split_merge=0 or 'auto' (no moves in a distributed fit)") in str(distributed_results["split_merge_error"])
    assert int(distributed_results["local/n_samples_seen_"]) == 100
    # Rank 0's data were valid: it stops because rank 1's were not.
    assert "the data on rank(s) [1] failed validation" in str(distributed_results["bad_shard_error"])
    assert "Out-of-core fitting inside a torch.distributed group is not supported" in str(
        distributed_results["chunks_error"])
