"""Every recipe config composes with Hydra's compose API, and the recipes run on small inputs."""

import importlib.util
import json
import math
import statistics
from pathlib import Path

import pytest

hydra = pytest.importorskip("hydra")
from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from omegaconf.errors import ValidationError  # noqa: E402

from torchcgmm.apps.configs import register  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "torchcgmm" / "conf")
register()  # the config schemas


def _recipe(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "recipes" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    "config_name",
    ["fit_mixtures", "benchmark_em", "density_benchmark", "online_learning", "benchmark_online", "regression_accuracy",
     "regression_speed", "skill_recognition", "robot_reproduction", "skill_transfer", "benchmark"],
)
def test_every_config_composes(config_name):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name=config_name)
    assert cfg is not None


def test_fit_mixtures_on_the_bundled_data(tmp_path):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="fit_mixtures", overrides=["max_iter=60"])
    rows = _recipe("fit_mixtures").run(cfg, tmp_path)
    by_model = {row["model"]: row for row in rows}
    assert by_model["CGMM"]["bic"] < by_model["GMM"]["bic"] - 1000
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["n_samples"] == 900 and len(saved["results"]) == 3
    assert "CGMM" in _recipe("fit_mixtures").format_table(rows)


def test_fit_mixtures_reads_a_user_csv(tmp_path):
    data = tmp_path / "points.csv"
    data.write_text("\n".join(f"{i % 7},{(i * 3) % 11},{i % 5}" for i in range(60)))
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="fit_mixtures", overrides=[f"data.path={data}", "n_components=2",
                                                             "data.columns=[0,1]", "max_iter=10"])
    rows = _recipe("fit_mixtures").run(cfg, tmp_path / "out")
    assert len(rows) == 3


def test_fit_mixtures_names_a_missing_file(tmp_path):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="fit_mixtures", overrides=[f"data.path={tmp_path / 'missing.csv'}"])
    with pytest.raises(FileNotFoundError, match="no such file. Pass a CSV"):
        _recipe("fit_mixtures").run(cfg, tmp_path)


def test_benchmark_runs_on_a_tiny_size():
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="benchmark_em", overrides=["sizes=[[2000,3,4]]", "repeats=1",
                                                             "short_iterations=1", "long_iterations=2"])
    module = _recipe("benchmark_em")
    rows = module.run(cfg)
    assert set(rows[0]["seconds"]) == {"sklearn GMM", "torchcgmm GMM", "CGMM thesis", "CGMM profile"}
    assert "sk/GMM" in module.format_table(rows)


def test_benchmark_times_whole_fits_on_a_tiny_size():
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="benchmark", overrides=["whole_fit.n_samples=1500", "whole_fit.n_features=3",
                                                          "whole_fit.n_components=3", "whole_fit.repeats=1"])
    whole = _recipe("benchmark").whole_fits(cfg.whole_fit)
    assert set(whole["fits"]) == {"sklearn", "gmm", "cgmm", "cgmm_every_step"}
    for fit in whole["fits"].values():
        assert fit["seconds"] > 0 and fit["n_iter"] >= 1
    # The curved model is not worse on its training data than the flat one it generalises.
    assert whole["fits"]["cgmm"]["mean_log_likelihood"] >= whole["fits"]["gmm"]["mean_log_likelihood"] - 0.01


def test_the_benchmark_s_before_column_searches_every_step_and_restores_the_default():
    module = _recipe("benchmark")
    from torchcgmm.kernels import SampleFrameStatistics

    with module.every_step_searched():
        assert SampleFrameStatistics.step_noise_share == 0.0
        assert module.before_estimator(3).frame_search_interval == 1
    assert SampleFrameStatistics.step_noise_share == 0.1


def test_density_preset_composes():
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="density_benchmark", overrides=["experiment=ch4_density"])
    assert list(cfg.n_components) == list(range(1, 11)) and cfg.max_iter == 200


def test_unknown_group_option_fails_before_any_work():
    from hydra.errors import MissingConfigException

    with initialize_config_dir(config_dir=CONF, version_base=None):
        with pytest.raises(MissingConfigException, match="density_everything"):
            compose(config_name="density_benchmark", overrides=["data=density_everything"])


def test_density_benchmark_on_a_tiny_grid(tmp_path):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="density_benchmark", overrides=[
            "data.names=[curved_2d,wine]", "n_components=[1,2]", "max_iter=15",
            "fuzziness.values=[null,1.2]", "fuzziness.datasets=[curved_2d]", "fuzziness.max_iter=10"])
    results = _recipe("density_benchmark").run(cfg, tmp_path / "run", tmp_path / "docs")
    assert len(results["rows"]) == 2 * 2 * 4
    assert set(results["claims"]["bic"]) == {"curved_2d", "wine"}
    assert "curved_2d" in results["claims"]["fuzziness"]
    for figure in ("density_bic.png", "density_convergence.png", "density_fuzziness.png"):
        assert (tmp_path / "docs" / "figures" / figure).stat().st_size > 1000
    summary = (tmp_path / "docs" / "results" / "density.md").read_text()
    assert "Claim 1" in summary and "Claim 2" in summary
    assert (tmp_path / "run" / "density_bic.csv").read_text().startswith("dataset,model,K,bic")


def test_online_learning_on_one_glyph(tmp_path):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="online_learning", overrides=[
            "data.names=[glyph_6]", "fuzziness=[null,1.2]", "n_components=3", "record_every=100",
            "models.CGMM.max_iter=30", "models.GMM.max_iter=30", "seed_check.names=[glyph_6,wine]",
            "seed_check.n_seeds=2"])
    out = _recipe("online_learning").run(cfg, tmp_path / "run", tmp_path / "docs")
    assert set(out["runs"]) == {("glyph_6", "CGMM", "posterior"), ("glyph_6", "CGMM", "m=1.2"),
                                ("glyph_6", "GMM", "posterior")}
    run = out["runs"][("glyph_6", "CGMM", "m=1.2")]
    assert run["steps"][-1] == 503 and run["n_history"] == 831
    assert run["final_rl"]["new"] > 0.5
    assert run["bytes_incremental"] < run["bytes_batch"] / 10
    summary = (tmp_path / "docs" / "results" / "online.md").read_text()
    assert "Tables 5.1" in summary
    assert (tmp_path / "docs" / "figures" / "online_rl.png").stat().st_size > 1000
    # The seed check runs on the named sets that the run has (wine is not among them here).
    assert set(out["seed_check"]) == {("glyph_6", "CGMM"), ("glyph_6", "GMM")}
    assert all(len(check.rl_new) == len(check.rl_new_warm_refit) == len(check.history_change)
               == len(check.batch_history_change) == len(check.warm_refit_history_change) == 2
               for check in out["seed_check"].values())
    assert "| glyph_6 | CGMM | " in summary.split("The history claim at the same seeds")[1]
    assert "## Seed dependence" in summary and "| glyph_6 | CGMM | warm refit |" in summary
    # The levels model against model: the CGMM's Θ_M against the GMM's, on both data.
    from torchcgmm.experiments import online

    (comparison,) = online.level_comparisons(out["seed_check"])
    assert (comparison.dataset, comparison.model, comparison.other, comparison.n_seeds) == ("glyph_6", "CGMM", "GMM", 2)
    cgmm, gmm = out["seed_check"][("glyph_6", "CGMM")], out["seed_check"][("glyph_6", "GMM")]
    assert comparison.above_online_new == sum(a > b for a, b in zip(cgmm.online_on_new, gmm.online_on_new))
    assert comparison.medians_history[2] == statistics.median(gmm.batch_on_history)
    assert "| glyph_6 | CGMM / GMM | X_new | " in summary and "| glyph_6 | CGMM / GMM | X_his | " in summary
    assert math.isfinite(run["final_rl_warm_refit"])
    for verdict in out["claims"].values():
        levels = verdict["history_levels"]
        assert levels["online"] - levels["history"] == verdict["history_change"]
        assert levels["batch"] - levels["history"] == verdict["batch_history_change"]


def test_level_comparisons_count_the_seeds_where_one_online_model_scores_higher():
    from torchcgmm.experiments import online

    def spread(online_new, online_history, batch_new, batch_history):
        n = len(online_new)
        return online.SeedSpread([0.9] * n, [0.9] * n, [0.0] * n, [0.0] * n, [0.0] * n,
                                 online_new, online_history, batch_new, batch_history)

    spreads = {("wine", "CGMM"): spread([-10.0, -12.0, -11.0], [-9.0, -9.5, -11.0], [-9.9, -11.0, -10.5], [-9.0] * 3),
               ("wine", "GMM"): spread([-11.0, -11.5, -11.5], [-10.0, -9.0, -10.0], [-10.5, -11.8, -10.8],
                                       [-9.2, -9.6, -9.8])}
    (c,) = online.level_comparisons(spreads)
    assert (c.model, c.other, c.n_seeds) == ("CGMM", "GMM", 3)
    assert (c.above_online_new, c.above_online_history) == (2, 1)  # -10 > -11, -11 > -11.5; -9 > -10 only
    assert (c.above_batch_new, c.above_batch_history) == (1, 2)  # -10 > -10.5; -9 > -9.2, -9.5 > -9.6
    assert c.medians_new == (-11.0, -11.5, -10.8) and c.medians_history == (-9.5, -10.0, -9.6)
    lines = online.seed_markdown(spreads, {"wine": 0.5})
    assert "| wine | CGMM / GMM | X_new | 2/3 | 1/3 | -11.000 / -11.500 / -10.800 |" in lines
    spreads[("wine", "GMM")] = spread([-11.0], [-10.0], [-10.5], [-9.2])
    with pytest.raises(ValueError, match="ran 3 seeds for CGMM and 1 for GMM: compare models over the same seeds"):
        online.level_comparisons(spreads)


def test_a_failed_history_claim_is_reported_with_the_levels_behind_it(tmp_path):
    from torchcgmm.experiments import online

    table = {"L_history_on_new": -20.0, "L_online_on_new": -11.0, "L_all_on_new": -10.5,
             "L_history_on_history": -9.5, "L_online_on_history": -10.5, "L_all_on_history": -10.0,
             "L_warm_refit_on_history": -10.4}
    run = {"table": table, "final_rl": {"new": 0.95, "all": 0.9, "history": 0.0}, "n_history": 10, "n_new": 5,
           "bytes_incremental": 1, "bytes_batch": 2}
    results = {("wine", "CGMM", "posterior"): run}
    verdicts = online.claims(results)
    assert not verdicts["wine/CGMM/posterior"]["history_held"]  # -1.0 against the batch model's -0.5
    summary = online.summary_markdown(results, verdicts, tmp_path / "rl.png", "cmd")
    assert ("- wine/CGMM/posterior: RL(X_new) = 0.950 (threshold 0.5), ΔL on X_his = -1.000 (batch model: -0.500); "
            "L on X_his: Θ_his -9.500, Θ_M -10.500, Θ_all -10.000, the batch EM on all the data from Θ_his -10.400") \
        in summary


def test_online_benchmark_on_a_tiny_stream():
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="benchmark_online", overrides=[
            "sequential_samples=50", "per_call_samples=20", "minibatch_samples=[2000,4000]", "chunk=1000", "n_features=3",
            "n_components=2"])
    result = _recipe("benchmark_online").run(cfg)
    assert result["sequential_samples_per_second"] > 0 and len(result["peak_rss_mib"]) == 2
    assert set(result["per_call_samples_per_second"]) == {"cgmm", "gmm"}
    assert all(rate > 0 for rate in result["per_call_samples_per_second"].values())


def test_regression_accuracy_on_synthetic_trajectories(tmp_path):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="regression_accuracy", overrides=[
            "data.names=[]", "data.synthetic=true", "n_components=[3]", "data.n_steps=40",
            "examples=[synthetic]", "bic_range=[2,3]"])
    out = _recipe("regression_accuracy").run(cfg, tmp_path / "run", tmp_path / "docs")
    methods = {row["method"] for row in out["rows"]}
    assert {"CGMR-laplace", "CGMR-prior", "CGMR-thesis", "GMR", "GMM-GPR", "gmr package"} <= methods
    assert all(row["test"] >= 0 for row in out["rows"])
    # Every method also at the size BIC chose in the range (the CGMM's for the CGMR weightings).
    chosen = {row["method"]: row["n_components"] for row in out["rows"] if row["K"] == "BIC"}
    assert set(chosen) == methods and set(chosen.values()) <= {2, 3}
    assert len({chosen[m] for m in methods if m.startswith("CGMR")}) == 1
    summary = (tmp_path / "docs" / "results" / "regression.md").read_text()
    assert "CGMR against GMR" in summary and "K by BIC" in summary and "At the size BIC chooses" in summary
    assert (tmp_path / "docs" / "figures" / "regression_examples.png").stat().st_size > 1000


@pytest.mark.parametrize("bic_range", [[3, 2], [0, 4], [2]])
def test_regression_accuracy_names_the_fix_for_a_bad_bic_range(bic_range):
    from torchcgmm.experiments.regression import evaluate_shape

    with pytest.raises(ValueError, match=r"bic_range must be \[smallest, largest\] with 1 ≤ smallest ≤ largest; got .*"
                                         r"bic_range=null to skip"):
        evaluate_shape("synthetic", [3], 4, 40, bic_range=bic_range)


def test_skill_recognition_lifelong_part(tmp_path):
    pytest.importorskip("tslearn")
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="skill_recognition", overrides=[
            "lasa=false", "skills_batch=4", "skills_incremental=2", "models.CGMM.max_iter=15", "n_components=2"])
    results = _recipe("skill_recognition").run(cfg, tmp_path / "run", tmp_path / "docs")
    for name in ("CGMM", "GMM"):
        assert len(results["lifelong"][name]["curve"]) == 3
        assert results["lifelong"][name]["recognition_accuracy"] == 1.0
    assert (tmp_path / "docs" / "figures" / "lifelong_skills.png").stat().st_size > 1000
    assert "Fig. 8.8" in (tmp_path / "docs" / "results" / "recognition.md").read_text()


def test_robot_reproduction_on_two_skills(tmp_path):
    pytest.importorskip("pytorch_kinematics")
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="robot_reproduction", overrides=[
            "skills=[CI,PP]", "n_demos=3", "n_components=2", "convergence_states=2",
            "benchmark.n_trajectories=2", "benchmark.n_steps=6", "benchmark.with_pytorch_kinematics=false"])
    results = _recipe("robot_reproduction").run(cfg, tmp_path / "out", tmp_path / "docs")
    assert set(results["table"]) == {"CGMM-CGMR", "GMM-GMR"}
    for per in results["table"].values():
        assert set(per) == {"CI", "PP"} and all(0 < v["hand_mm"] < 200 for v in per.values())
    assert all(v["converged"] > 0.9 for per in results["ik"].values() for v in per.values())
    assert results["benchmark"]["rows"]["batched (trajectories and time)"]["max_position_error_mm"] < 0.1
    assert (tmp_path / "docs" / "results" / "robot.md").read_text().count("\n| CI |") == 1  # Table 8.2 row
    assert (tmp_path / "docs" / "figures" / "robot_convergence.png").is_file()
    assert json.loads((tmp_path / "out" / "robot_results.json").read_text())["config"]["n_demos"] == 3


def test_api_reference_is_current():
    spec = importlib.util.spec_from_file_location("make_api", ROOT / "docs" / "make_api.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (ROOT / "docs" / "api.md").read_text() == module.render(), "run: python docs/make_api.py"


def test_benchmark_recipe_on_a_tiny_grid(tmp_path):
    pytest.importorskip("pytorch_kinematics")
    pytest.importorskip("gmr")
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = compose(config_name="benchmark", overrides=[
            "em.n_samples=[3000]", "em.n_features=[3]", "em.n_components=[4]", "em.cgmm_max_samples=3000",
            "online.sequential_samples=100", "online.per_call_samples=20", "online.minibatch_samples=[5000]",
            "ik.n_trajectories=2", "ik.n_steps=6",
            "ik.with_pytorch_kinematics=false", "regression.repeats=1", "regression.lasa.names=[Angle]",
            "regression.lasa.n_components=[2]", "curved_fit.n_samples=1500", "curved_fit.n_features=3",
            "curved_fit.n_components=2", "curved_fit.flat_components=[2,4]"])
    module = _recipe("benchmark")
    results = module.run(cfg, tmp_path)
    row = results["em"][0]
    assert row["n_samples"] == 3000 and row["sklearn"] > 0 and row["gmm"] > 0 and "cgmm_profile" in row
    assert 0 < row["flop_bound"] < row["gmm"] * 10
    assert json.loads((tmp_path / "benchmark.json").read_text())["machine"]["peak_gemm_gflops"] > 0
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "performance.md").write_text("# Performance\n\n<!-- benchmark:start -->\nold\n<!-- benchmark:end -->\n\nanalysis\n")
    text = module.write_docs(results, docs, "python recipes/benchmark.py").read_text()
    assert "old" not in text and "| 3,000 | 3 | 4 |" in text and text.endswith("analysis\n")
    (lasa,) = results["regression"]["lasa"]  # CGMR and GMR fitted and queried on the one shape, each part timed
    assert lasa["n_shapes"] == 1 and lasa["n_components"] == 2
    assert all(lasa[part] > 0 for part in ("cgmr_fit", "cgmr_predict", "gmr_fit", "gmr_predict"))
    assert "LASA, 1 shape, K = 2: CGMR fit" in text and "CGMR / GMR = " in text
    curved = results["curved_fit"]["fits"]  # the CGMM at the components' number, the GMM at each size asked for
    assert set(curved) == {"cgmm", "gmm_2", "gmm_4"} and all(fit["seconds"] > 0 and math.isfinite(fit["bic"])
                                                            for fit in curved.values())
    assert "Whole fits from scratch on 2 curved components, 1,500 × 3" in text and "torchcgmm GMM K = 4" in text
    with pytest.raises(ValidationError, match=r"Invalid value 'huge', expected one of \[full, quick\]"):
        OmegaConf.merge(cfg, {"preset": "huge"})


def test_the_robot_config_writes_out_the_ik_defaults_unchanged():
    # conf/robot/sawyer.yaml spells NullSpaceIK's parameters out; they must stay its defaults, so that
    # the constructor is the one place they are set.
    import inspect

    from torchcgmm.robot import NullSpaceIK

    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = compose(config_name="skill_transfer")
    written = {key: value for key, value in OmegaConf.to_container(cfg.robot.ik).items() if key != "_target_"}
    defaults = {name: parameter.default for name, parameter in inspect.signature(NullSpaceIK).parameters.items()
                if name != "robot"}
    assert written == defaults
