"""The main job (recipes/skill_transfer.py): configs compose, bad configs fail before work, a tiny run
leaves the .rrd / metrics / library / trajectories and the .rrd holds every stage."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

hydra = pytest.importorskip("hydra")
pytest.importorskip("rerun")
pytest.importorskip("pytorch_kinematics")
from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.errors import ConfigCompositionException  # noqa: E402

from torchcgmm.apps.configs import register  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "torchcgmm" / "conf")
register()  # the config schemas
TINY = ["data.skills=[CI,PP]", "data.n_demos=4", "data.n_batch=3", "model.n_components=2", "model.max_iter=10"]


def _recipe():
    spec = importlib.util.spec_from_file_location("skill_transfer", ROOT / "recipes" / "skill_transfer.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _compose(overrides, config_name="skill_transfer"):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        return compose(config_name=config_name, overrides=overrides)


@pytest.mark.parametrize("group,options", [
    ("model", ["cgmm", "cgmm_eo", "gmm", "fgmm"]),
    ("regression", ["auto", "cgmr", "gmr", "gpr"]),
    ("data", ["synthetic_skills", "lasa", "recordings"]),
    ("robot", ["sawyer"]),
    ("logger", ["rerun_file", "rerun_viewer", "none"]),
])
def test_every_group_option_composes(group, options):
    for option in options:
        cfg = _compose([f"{group}={option}"])
        assert cfg[group] is not None


@pytest.mark.parametrize("config_name,preset", [("density_benchmark", "ch4_density"), ("online_learning", "ch5_online"),
                                                ("skill_transfer", "ch8_skills")])
def test_experiment_presets_drive_their_recipes(config_name, preset):
    cfg = _compose([f"experiment={preset}"], config_name)
    if preset == "ch8_skills":
        assert cfg.data.n_demos == 20 and cfg.data.n_batch == 10
    if preset == "ch4_density":
        assert list(cfg.n_components) == list(range(1, 11))


def test_unknown_group_option_fails_at_composition():
    with pytest.raises(ConfigCompositionException, match="model"):
        _compose(["model=bayesian"])


@pytest.mark.parametrize("config_name,overrides,message", [
    ("skill_transfer", ["logger.kind=tensorboard"], r"Invalid value 'tensorboard', expected one of \[file, viewer, none\]"),
    ("skill_transfer", ["data.kind=vicon"], r"Invalid value 'vicon', expected one of \[synthetic_skills, lasa, recordings\]"),
    ("skill_transfer", ["random_state=abc"], "Value 'abc' of type 'str' could not be converted to Integer"),
    ("skill_transfer", ["figures=maybe"], "Value 'maybe' is not a valid bool"),
    ("skill_transfer", ["data.n_batch=two"], "Value 'two' of type 'str' could not be converted to Integer"),
    ("skill_transfer", ["robot.tool_frame=[1,2]"], "Invalid value assigned: int is not a ListConfig"),
    ("skill_transfer", ["robot.export.sample_rate=fast"], "Value 'fast' of type 'str' could not be converted to Float"),
    # A group option written for another recipe: each recipe types its data with its own schema.
    ("density_benchmark", ["data=lasa"], "LasaSkills is not a subclass of DensityData"),
    ("skill_transfer", ["data=density_default"], "DensityData is not a subclass of SkillData"),
    ("online_learning", ["data=regression_lasa"], "RegressionData is not a subclass of OnlineData"),
    ("benchmark", ["preset=fastest"], r"Invalid value 'fastest', expected one of \[full, quick\]"),
    ("benchmark_em", ["sizes=[10000,3,6]"], "sizes"),
    ("density_benchmark", ["max_iter=1.5"], "Value '1.5' of type 'float' could not be converted to Integer"),
])
def test_a_wrong_key_or_type_fails_at_composition(config_name, overrides, message):
    with pytest.raises(ConfigCompositionException) as caught:
        _compose(overrides, config_name)
    chain, error = [], caught.value
    while error is not None:
        chain.append(str(error))
        error = error.__cause__
    assert re.search(message, "\n".join(chain)), chain


@pytest.mark.parametrize("preset,message", [
    ("data:\n  demos_per_skill: 3\n", "Key 'demos_per_skill' not in 'SyntheticSkills'"),
    ("robot:\n  export:\n    speed: 3\n", "Key 'speed' not in 'ExportConfig'"),
    ("logger:\n  kind: tensorboard\n", r"Invalid value 'tensorboard', expected one of \[file, viewer, none\]"),
    ("selection:\n  n_components_range: 4\n", "n_components_range"),
])
def test_a_users_preset_with_a_misspelt_key_fails_at_composition(tmp_path, preset, message):
    """A preset of the user's own (``hydra.searchpath=[file://dir] experiment=mine``): without the
    schemas the misspelt key would be merged and silently ignored."""
    (tmp_path / "experiment").mkdir()
    (tmp_path / "experiment" / "mine.yaml").write_text("# @package _global_\n" + preset)
    with pytest.raises(ConfigCompositionException, match=message):
        _compose([f"hydra.searchpath=[file://{tmp_path}]", "experiment=mine"])


@pytest.mark.parametrize("overrides,message", [
    (["model.n_components=0"], "The 'n_components' parameter of CurvedGaussianMixture must be an int in the range"),
    (["model=gmm", "regression=cgmr"], "regression=CGMR needs a CurvedGaussianMixture model"),
    (["model=fgmm"], "has no regressor"),
    (["robot.ik.null_damping=0"], "The 'null_damping' parameter of NullSpaceIK"),
    (["data=recordings", "data.directory=/nonexistent/recordings"], "is not a directory"),
    (["data=recordings"], r"data.directory must be set \(e.g. data=recordings data.directory=/path/to/recordings\)"),
    (["data.n_batch=1"], "at least 2 demos"),
    (["selection.n_components_range=[5,2]"], r"selection.n_components_range=\[5, 2\] must be \[smallest, largest\]"),
    (["robot.limits.acceleration=-1"], "JointLimits.acceleration must be positive for every joint"),
    (["robot.tool_frame=[[1,2]]"], r"tool_frame must be \(xyz, rpy\)"),
])
def test_bad_configs_fail_before_any_work(tmp_path, overrides, message):
    recipe = _recipe()
    with pytest.raises(recipe.ConfigError, match=message):
        recipe.run(_compose(overrides), tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_tiny_run_leaves_every_output_and_logs_every_stage(tmp_path):
    from torchcgmm.pipeline import LifelongSkillLearner
    from torchcgmm.robot import JointTrajectory
    from torchcgmm.robot._sawyer import NEUTRAL_ROBOT
    from torchcgmm.viz import read_rrd_entities, skill_entity

    metrics = _recipe().run(_compose(TINY), tmp_path)
    assert metrics["n_skills"] == 2 and metrics["n_new_demos"] == 2
    assert metrics["recognition_accuracy"] == 1.0
    for entry in metrics["skills"].values():
        assert entry["ik_reached"] > 0.95 and entry["robot_hand_mm"] < 60
        # What a Sawyer can execute: the URDF speeds, 2 rad/s², small steps, on the reference.
        assert entry["export_max_speed_ratio"] <= 1.01 and entry["export_max_acceleration_rad_s2"] <= 2.02
        assert entry["export_max_step_rad"] <= 0.2 and entry["export_path_error_mm"] <= 1.0
        assert entry["export_min_limit_margin_rad"] > 0 and entry["slowdown"] >= 1.0 - 1e-9
    assert json.loads((tmp_path / "metrics.json").read_text())["skills"].keys() == {"CI", "PP"}
    for name in ("recognition_scores.png", "hand_paths.png", "ik_errors.png"):
        assert (tmp_path / "figures" / name).is_file()
    learner = LifelongSkillLearner.load(tmp_path / "library")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # within the real robot's limits: no warning on load
        trajectory = JointTrajectory.load(tmp_path / "trajectories" / "CI.json")
    trajectory.validate()
    assert trajectory.velocities is not None and trajectory.accelerations is not None
    # The approach from the neutral pose, then the whole demonstration, at 100 points per second.
    np.testing.assert_allclose(trajectory.positions[0], NEUTRAL_ROBOT, atol=1e-12)
    on_path = np.isfinite(trajectory.demonstration_times)
    assert on_path[-1] and not on_path[0]
    assert trajectory.demonstration_times[on_path][-1] == pytest.approx(learner.skills_["CI"][0].time_[-1])
    gaps = np.diff(trajectory.times)
    assert np.median(gaps) == pytest.approx(0.01) and gaps.max() <= 0.015 + 1e-9

    counts = read_rrd_entities(tmp_path / "skill_transfer.rrd")
    for skill in ("CI", "PP"):
        model = learner.skills_[skill][1]
        steps = metrics["skills"][skill]["n_steps"]
        assert counts["/" + skill_entity(skill, "em/log_likelihood")] == model.n_iter_
        assert counts["/" + skill_entity(skill, "incremental/log_likelihood")] == 1  # one new demo absorbed
        for i in range(3):
            assert counts["/" + skill_entity(skill, f"demos/raw/{i}")] == 1
            assert counts["/" + skill_entity(skill, f"demos/aligned/{i}")] == 1
        assert counts["/" + skill_entity(skill, "model/axes")] == 1 and counts["/" + skill_entity(skill, "model/outlines")] == 1
        assert counts["/" + skill_entity(skill, "reference/hand")] == 1
        for entity in ("skeleton", "ee_target", "ee_achieved", "elbow_target", "elbow_achieved", "errors/position_mm",
                       "errors/orientation_x", "errors/elbow_mm"):
            assert counts["/" + skill_entity(skill, f"robot/{entity}")] == steps
    assert counts["/recognition/scores"] == 1


def test_users_recordings_directory(tmp_path):
    from torchcgmm.datasets import skill_recording
    from torchcgmm.perception import write_recording

    for skill in ("CI", "PP"):
        (tmp_path / "data" / skill).mkdir(parents=True)
        write_recording(tmp_path / "data" / skill / "session.csv", skill_recording(skill, 4, random_state=1))
    overrides = ["data=recordings", f"data.directory={tmp_path / 'data'}", "data.n_batch=3", "model.n_components=2",
                 "model.max_iter=10", "logger=none", "figures=false"]
    metrics = _recipe().run(_compose(overrides), tmp_path / "run")
    assert set(metrics["skills"]) == {"CI", "PP"} and metrics["recognition_accuracy"] == 1.0
    assert not (tmp_path / "run" / "skill_transfer.rrd").exists()


def test_command_line_reports_a_config_error(tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "recipes" / "skill_transfer.py"), "model.n_components=0",
                             f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "The 'n_components' parameter of CurvedGaussianMixture" in result.stderr + result.stdout


def test_model_size_by_bic_keeps_a_three_stroke_skill_on_its_demos():
    """The failing case of the default run before: the saw (SA, three strokes) with K = 4 components
    regressed a reference 5.6× its floor; a size chosen by BIC keeps it within 1.5×."""
    from torchcgmm import CGMR, CurvedGaussianMixture
    from torchcgmm.experiments import transfer
    from torchcgmm.metrics import root_mean_squared_norm_error
    from torchcgmm.pipeline import DTWAligner
    from torchcgmm.robot import Retargeting

    recordings = transfer.load_recordings("synthetic_skills", skills=["SA"], n_demos=8, random_state=0)
    data = transfer.split_demonstrations(recordings, 6, 0)
    retargeting = Retargeting()
    errors = {}
    for name, size_range in (("K=4", None), ("BIC", (2, 8))):
        mixture = CurvedGaussianMixture(4, random_state=0, max_iter=60)
        learner, _ = transfer.learn(data, mixture, DTWAligner(time_step=1 / 60), None, size_range)
        aligner, model = learner.skills_["SA"]
        regressor = CGMR().set_params(mixture=model, prefit=True, standardize=False).fit(None)
        reference = retargeting(transfer._reference_states(regressor, aligner.time_))[0].numpy()
        demos = retargeting(aligner.transform(data.batch["SA"] + [d for _, d in data.new])[:, :, 1:])[0].numpy()
        floor = root_mean_squared_norm_error(demos.mean(axis=0), demos)
        errors[name] = root_mean_squared_norm_error(reference, demos) / floor
        step = np.linalg.norm(np.diff(reference, axis=0), axis=-1).max()
        assert step <= 1.5 * np.linalg.norm(np.diff(demos, axis=1), axis=-1).max()
    # BIC picks K = 6 here, 1.50× its floor (K = 7 and 8: 1.38×, 1.30×): the 1.5× bound is
    # the main job's, which holds there; this guards the K = 4 failure (4.3× here, 5.6× before).
    assert errors["K=4"] > 3.0 and errors["BIC"] <= 1.6


def test_the_installed_entry_point_runs_the_same_app(tmp_path):
    from importlib.metadata import entry_points

    (script,) = [e for e in entry_points(group="console_scripts") if e.name == "torchcgmm-skill-transfer"]
    from torchcgmm.apps import skill_transfer

    assert script.load() is skill_transfer.main and _recipe().main is skill_transfer.main
    result = subprocess.run([sys.executable, "-m", "torchcgmm.apps.skill_transfer", "model.n_components=0",
                             f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "The 'n_components' parameter of CurvedGaussianMixture" in result.stderr + result.stdout


def test_the_console_lists_only_the_outputs_written(tmp_path):
    result = subprocess.run([sys.executable, str(ROOT / "recipes" / "skill_transfer.py"), *TINY, "logger=none",
                             "figures=false", f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    (line,) = [line for line in result.stdout.splitlines() if line.startswith("outputs: ")]
    assert line.endswith("(metrics.json, library/, trajectories/)") and not (tmp_path / "skill_transfer.rrd").exists()
    assert "floor" in result.stdout and "tracking" in result.stdout  # the columns say what they measure against


def test_a_sweep_leaves_a_side_by_side_summary(tmp_path):
    from torchcgmm.apps.callbacks import summarize_sweep

    assert summarize_sweep(tmp_path) is None  # no job finished: nothing written
    for job, (model, error) in enumerate((("cgmm", 11.3), ("gmm", 14.2))):
        (tmp_path / str(job) / ".hydra").mkdir(parents=True)
        (tmp_path / str(job) / ".hydra" / "overrides.yaml").write_text(f"- model={model}\n")
        skill = {"reference_hand_mm": error, "floor_hand_mm": 8.3}
        mean = {"reference_hand_mm": error, "robot_hand_mm": error + 1, "tracking_mm": 0.5, "robot_elbow_mm": 40.0,
                "ik_reached": 1.0, "slowdown": 1.2}
        (tmp_path / str(job) / "metrics.json").write_text(json.dumps(
            {"recognition_accuracy": 1.0, "mean": mean, "skills": {"SA": skill}}))
    text = summarize_sweep(tmp_path).read_text()
    assert "| 0 | model=cgmm | 100.0% | 11.3 |" in text and "| 1 | model=gmm | 100.0% | 14.2 |" in text
    assert "| 11.3 / 8.3 |" in text and "SA reference / floor (mm)" in text
    assert (tmp_path / "summary.csv").read_text().count("\n") == 3


def test_the_main_job_config_registers_the_sweep_summary():
    cfg = _compose([], "skill_transfer")
    from hydra.core.global_hydra import GlobalHydra  # noqa: F401  (composed with the hydra node)

    with initialize_config_dir(config_dir=CONF, version_base=None):
        hydra_cfg = compose(config_name="skill_transfer", return_hydra_config=True)
    assert hydra_cfg.hydra.callbacks.sweep_summary._target_ == "torchcgmm.apps.callbacks.SweepSummary"
    assert cfg is not None
