"""scikit-learn's own mixture tests (the installed ``sklearn/mixture/tests/test_gaussian_mixture.py``
and ``test_mixture.py``, unchanged) run against torchcgmm.GaussianMixture through the plugin
tests/sklearn_swap.py, in a subprocess."""

import collections
import os
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import sklearn

ROOT = Path(__file__).resolve().parents[2]
SKLEARN = Path(sklearn.__file__).parent

#: The tests that cannot pass against a class other than scikit-learn's own, and why.
EXPECTED_FAILURES = {
    "test_gaussian_mixture::test_check_weights":
        "matches scikit-learn's message, which swaps the two numbers ('got max value <the minimum>, min value "
        "<the maximum>'); ours names them correctly",
    "test_gaussian_mixture::test_gaussian_mixture_precisions_init":
        "calls scikit-learn's private _set_parameters(tuple) and _initialize(X, resp), whose signatures are "
        "scikit-learn's internals (ours: _initialize(data, generator))",
    "test_gaussian_mixture::test_gaussian_mixture_precisions_init_diag":
        "builds precisions_init from scikit-learn's KMeans(random_state=0) labels and expects our seeded k-means "
        "to order the two components as that KMeans does; ours finds the same partition, in the other order",
    "test_gaussian_mixture::test_gaussian_mixture_all_init_does_not_estimate_gaussian_parameters":
        "mocks scikit-learn's private _estimate_gaussian_parameters and counts its calls, which our class never makes",
}
#: Skipped by scikit-learn itself unless SCIPY_ARRAY_API=1 (its array-API checks).
EXPECTED_SKIPS = {
    "test_gaussian_mixture::test_gaussian_mixture_array_api_compliance",
    "test_gaussian_mixture::test_gaussian_mixture_raises_where_array_api_not_implemented",
}


def test_scikit_learns_own_mixture_tests_pass_against_our_class(tmp_path):
    report = tmp_path / "report.xml"
    files = [str(SKLEARN / "mixture" / "tests" / name) for name in ("test_gaussian_mixture.py", "test_mixture.py")]
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "tests.sklearn_swap", f"--rootdir={SKLEARN}", "-p", "no:cacheprovider",
         "-q", f"--junitxml={report}", *files],
        cwd=tmp_path, env=environment, capture_output=True, text=True, timeout=900)
    assert report.exists(), result.stdout[-3000:] + result.stderr[-3000:]
    outcomes = collections.defaultdict(set)
    for case in ElementTree.parse(report).getroot().iter("testcase"):
        name = case.get("classname").split(".")[-1] + "::" + case.get("name").split("[")[0]
        failed = case.find("failure") is not None or case.find("error") is not None
        outcomes[name].add("fail" if failed else "skip" if case.find("skipped") is not None else "pass")
    status = {name: "fail" if "fail" in seen else "pass" if "pass" in seen else "skip" for name, seen in outcomes.items()}
    # Every function is one of scikit-learn's: the swap reached both files (test_mixture has 2).
    assert sum(name.startswith("test_mixture::") for name in status) == 2
    failed = {name for name, s in status.items() if s == "fail"}
    skipped = {name for name, s in status.items() if s == "skip"}
    assert failed <= set(EXPECTED_FAILURES), (sorted(failed - set(EXPECTED_FAILURES)), result.stdout[-5000:])
    # They fail only against our class, so they also show that the swap took place; one that starts
    # passing leaves this list.
    assert failed == set(EXPECTED_FAILURES), sorted(set(EXPECTED_FAILURES) - failed)
    assert skipped <= EXPECTED_SKIPS, sorted(skipped - EXPECTED_SKIPS)
    passed = sum(s == "pass" for s in status.values())
    assert passed >= len(status) - len(EXPECTED_FAILURES) - len(EXPECTED_SKIPS) and passed >= 37, status
