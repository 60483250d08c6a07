"""The recipes' configuration schemas: dataclasses in Hydra's ConfigStore.

Every recipe's primary config (``torchcgmm/conf/<recipe>.yaml``) and every option of its own groups
(``data/``, ``logger/``, ``robot/``) names its schema first in its defaults list, so Hydra checks
keys and types while it composes, before a recipe runs:

- a key that is not in the schema fails (``data.nm=[1]``: "Could not override 'data.nm'");
- a value of the wrong type fails (``random_state=abc``, ``logger.kind=tensorboard``);
- a group option written for another recipe fails: each recipe types its ``data`` with its own
  schema, so ``density_benchmark.py data=lasa`` stops with "LasaSkills is not a subclass of
  DensityData".

The estimator nodes (``model/``, ``regression/`` and ``robot.ik``, each a ``_target_``) are typed
``Any`` here: their parameters are checked by the estimators' own declarative constraints
(``_parameter_constraints``), which the recipes apply to the instantiated objects before any work,
so each parameter's rule lives in one place. What no type can say (a range across two fields, a
directory that must exist) the recipes check before any work, too.

Call ``register()`` before composing one of these configs (the recipes and the installed app call it
when they are imported; calling it again changes nothing). Schema names end in ``_schema``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

__all__ = [
    "BenchmarkConfig", "BenchmarkEMConfig", "BenchmarkOnlineConfig", "DensityBenchmarkConfig", "DensityData",
    "FitMixturesConfig", "LasaFitTiming", "LasaSkills", "LoggerConfig", "LoggerKind", "OnlineData", "OnlineLearningConfig",
    "RecordedSkills", "RegressionAccuracyConfig", "RegressionData", "RegressionSpeedConfig", "RobotConfig",
    "RobotReproductionConfig", "SeedCheck", "SkillData", "SkillRecognitionConfig", "SkillSource", "SkillTransferConfig",
    "SyntheticSkills", "command_line", "register",
]


# ---------------------------------------------------------------------------------------------- groups

class SkillSource(str, Enum):
    """Where the main job's demonstrations come from (``data.kind``)."""

    synthetic_skills = "synthetic_skills"
    lasa = "lasa"
    recordings = "recordings"


@dataclass
class SkillData:
    """``data`` of the main job: demonstrations per skill, split into a batch and new ones."""

    kind: SkillSource = MISSING
    n_batch: int = MISSING             # labelled demos per skill for the batch phase (>= 2)
    time_step: float = MISSING         # s between two states
    skills: Optional[list[str]] = MISSING
    names: Optional[list[str]] = MISSING
    n_demos: Optional[int] = MISSING
    directory: Optional[str] = MISSING


@dataclass
class SyntheticSkills(SkillData):
    kind: SkillSource = SkillSource.synthetic_skills


@dataclass
class LasaSkills(SkillData):
    kind: SkillSource = SkillSource.lasa


@dataclass
class RecordedSkills(SkillData):
    kind: SkillSource = SkillSource.recordings
    directory: Optional[str] = MISSING  # <directory>/<skill name>/*.csv


@dataclass
class DensityData:
    """``data`` of the density benchmark: names from ``torchcgmm.datasets.DENSITY_DATASETS``."""

    names: list[str] = MISSING


@dataclass
class OnlineData:
    """``data`` of the online-learning recipe: the sets and the fraction held back as new data."""

    names: list[str] = MISSING
    new_fraction: float = MISSING


@dataclass
class SeedCheck:
    """The online-learning recipe's seed check: RL(X_new) and the history claim over ``n_seeds`` seeds on the sets named."""

    names: list[str] = MISSING
    n_seeds: int = MISSING


@dataclass
class RegressionData:
    """``data`` of the regression-accuracy recipe."""

    names: Optional[list[str]] = None  # None: every LASA shape
    synthetic: bool = MISSING
    n_steps: int = MISSING
    n_train: int = MISSING


class LoggerKind(str, Enum):
    """Where the main job logs its stages (``logger.kind``)."""

    file = "file"
    viewer = "viewer"
    none = "none"


@dataclass
class LoggerConfig:
    kind: LoggerKind = MISSING
    path: Optional[str] = None


@dataclass
class ExportConfig:
    """``robot.export``: how the IK solution becomes an executable joint trajectory."""

    sample_rate: float = MISSING
    approach_from_neutral: bool = MISSING
    keep_pace: bool = MISSING
    path_tolerance: float = MISSING


@dataclass
class RobotConfig:
    """``robot``: the IK solver, the tool frame, the joint limits, the export and the retargeting."""

    ik: Any = MISSING                       # a NullSpaceIK node (its own constraints apply)
    tool_frame: list[list[Any]] = MISSING   # [[x, y, z], [roll, pitch, yaw]] (Sawyer checks the numbers)
    limits: Any = MISSING                   # a JointLimits node
    export: ExportConfig = field(default_factory=ExportConfig)
    retargeting: Any = MISSING              # a Retargeting node


# ----------------------------------------------------------------------------------- primary configs

@dataclass
class SelectionConfig:
    n_components_range: list[int] = MISSING


@dataclass
class SkillTransferConfig:
    model: Any = MISSING
    regression: Any = MISSING
    data: SkillData = MISSING
    robot: RobotConfig = MISSING
    logger: LoggerConfig = MISSING
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    random_state: int = MISSING
    figures: bool = MISSING


@dataclass
class DensityFuzziness:
    values: list[Optional[float]] = MISSING
    datasets: list[str] = MISSING
    max_iter: int = MISSING


@dataclass
class DensityBenchmarkConfig:
    models: dict[str, Any] = field(default_factory=dict)
    data: DensityData = MISSING
    n_components: list[int] = MISSING
    max_iter: int = MISSING
    fuzziness: DensityFuzziness = field(default_factory=DensityFuzziness)
    docs_dir: str = MISSING


@dataclass
class OnlineLearningConfig:
    models: dict[str, Any] = field(default_factory=dict)
    data: OnlineData = MISSING
    n_components: int = MISSING
    fuzziness: list[Optional[float]] = MISSING
    record_every: int = MISSING
    random_state: int = MISSING
    seed_check: SeedCheck = MISSING
    docs_dir: str = MISSING


@dataclass
class RegressionAccuracyConfig:
    data: RegressionData = MISSING
    n_components: list[int] = MISSING
    bic_range: Optional[list[int]] = None  # [smallest, largest]: also each method at its BIC-chosen size
    use_gmr_package: bool = MISSING
    examples: list[str] = MISSING
    random_state: int = MISSING
    docs_dir: str = MISSING


@dataclass
class CSVData:
    path: Optional[str] = None          # None: the bundled bent clusters
    delimiter: str = MISSING
    skip_header: int = MISSING
    columns: Optional[list[int]] = None


@dataclass
class FitMixturesConfig:
    models: dict[str, Any] = field(default_factory=dict)
    data: CSVData = field(default_factory=CSVData)
    n_components: int = MISSING
    random_state: int = MISSING
    n_init: int = MISSING
    max_iter: int = MISSING


@dataclass
class BenchmarkEMConfig:
    sizes: list[list[int]] = MISSING    # [n_samples, n_features, n_components]
    repeats: int = MISSING
    short_iterations: int = MISSING
    long_iterations: int = MISSING
    random_state: int = MISSING
    output: str = MISSING


@dataclass
class EMGrid:
    n_samples: list[int] = MISSING
    n_features: list[int] = MISSING
    n_components: list[int] = MISSING
    cgmm_max_samples: int = MISSING
    repeats: int = MISSING
    short_iterations: int = MISSING
    long_iterations: int = MISSING
    small_samples: int = MISSING
    small_long_iterations: int = MISSING
    large_samples: int = MISSING
    large_repeats: int = MISSING


@dataclass
class LasaFitTiming:
    """Whole CGMR and GMR fits and predictions on LASA shapes (``regression_speed.lasa``)."""

    names: Optional[list[str]] = None  # None: every LASA shape
    n_components: list[int] = MISSING
    n_steps: int = MISSING  # demos resampled on normalised time (as regression_accuracy's data)
    n_train: int = MISSING  # demos 0..n_train-1 are fitted


@dataclass
class RegressionSpeedSizes:
    """The problem ``regression_speed`` times (also ``benchmark.regression``)."""

    n_queries: int = MISSING
    n_components: int = MISSING
    n_features: int = MISSING
    repeats: int = MISSING
    lasa: LasaFitTiming = field(default_factory=LasaFitTiming)


@dataclass
class RegressionSpeedConfig(RegressionSpeedSizes):
    random_state: int = MISSING


@dataclass
class OnlineSizes:
    """The stream ``benchmark_online`` times (also ``benchmark.online``)."""

    n_features: int = MISSING
    n_components: int = MISSING
    sequential_samples: int = MISSING
    per_call_samples: int = MISSING
    minibatch_size: int = MISSING
    minibatch_samples: list[int] = MISSING
    #: The sequential and one-per-call rates are the best of this many timed runs.
    timing_repeats: int = MISSING


@dataclass
class BenchmarkOnlineConfig(OnlineSizes):
    chunk: int = MISSING
    random_state: int = MISSING
    output: str = MISSING


@dataclass
class IKBenchmarkConfig:
    """The batched-IK benchmark's size (``benchmark.ik``, ``robot_reproduction.benchmark``)."""

    n_trajectories: int = MISSING
    n_steps: int = MISSING
    with_pytorch_kinematics: bool = MISSING


class BenchmarkPreset(str, Enum):
    full = "full"
    quick = "quick"


@dataclass
class WholeFitSize:
    """The size whose whole fits (initialisation included) ``benchmark.whole_fit`` times."""

    n_samples: int = MISSING
    n_features: int = MISSING
    n_components: int = MISSING
    repeats: int = MISSING


@dataclass
class CurvedWholeFitSize:
    """Whole fits on curved components (``benchmark.curved_fit``): the CGMM at ``n_components``
    against the GMM at each of ``flat_components``."""

    n_samples: int = MISSING
    n_features: int = MISSING
    n_components: int = MISSING
    flat_components: list[int] = MISSING
    repeats: int = MISSING


@dataclass
class BenchmarkConfig:
    preset: BenchmarkPreset = MISSING
    em: EMGrid = field(default_factory=EMGrid)
    whole_fit: WholeFitSize = field(default_factory=WholeFitSize)
    curved_fit: CurvedWholeFitSize = field(default_factory=CurvedWholeFitSize)
    regression: RegressionSpeedSizes = field(default_factory=RegressionSpeedSizes)
    online: OnlineSizes = field(default_factory=OnlineSizes)
    ik: IKBenchmarkConfig = field(default_factory=IKBenchmarkConfig)
    random_state: int = MISSING
    docs_dir: str = MISSING
    write_docs: bool = MISSING


@dataclass
class ReproductionBenchmark(IKBenchmarkConfig):
    run: bool = MISSING


@dataclass
class RobotReproductionConfig:
    robot: RobotConfig = MISSING
    methods: dict[str, Any] = field(default_factory=dict)
    n_components: int = MISSING
    n_demos: int = MISSING
    skills: list[str] = MISSING
    convergence_states: int = MISSING
    convergence_step_size: float = MISSING
    benchmark: ReproductionBenchmark = field(default_factory=ReproductionBenchmark)
    random_state: int = MISSING
    docs_dir: str = MISSING


@dataclass
class SkillRecognitionConfig:
    models: dict[str, Any] = field(default_factory=dict)
    n_components: int = MISSING
    lasa: bool = MISSING
    lasa_components: list[int] = MISSING
    skills_batch: int = MISSING
    skills_incremental: int = MISSING
    docs_dir: str = MISSING


PRIMARY = {
    "skill_transfer": SkillTransferConfig, "density_benchmark": DensityBenchmarkConfig,
    "online_learning": OnlineLearningConfig, "regression_accuracy": RegressionAccuracyConfig,
    "fit_mixtures": FitMixturesConfig, "regression_speed": RegressionSpeedConfig,
    "benchmark_online": BenchmarkOnlineConfig, "benchmark_em": BenchmarkEMConfig, "benchmark": BenchmarkConfig,
    "robot_reproduction": RobotReproductionConfig, "skill_recognition": SkillRecognitionConfig,
}
"""Each recipe's config name and its schema (stored as ``<name>_schema``)."""

GROUPS = {
    ("data", "synthetic_skills_schema"): SyntheticSkills, ("data", "lasa_schema"): LasaSkills,
    ("data", "recordings_schema"): RecordedSkills, ("data", "density_schema"): DensityData,
    ("data", "online_schema"): OnlineData, ("data", "regression_schema"): RegressionData,
    ("logger", "logger_schema"): LoggerConfig, ("robot", "robot_schema"): RobotConfig,
}
"""Each group option's schema, by (group, stored name)."""


def command_line(script: str) -> str:
    """The command that reproduces this run, for a results page: ``python recipes/<script>.py`` and
    the overrides given, without ``hydra.*`` ones (a run directory says nothing about the results)."""
    overrides = [argument for argument in sys.argv[1:] if not argument.startswith(("hydra.", "+hydra."))]
    return " ".join([f"python recipes/{script}.py", *overrides])


def register() -> None:
    """Store every schema in Hydra's ConfigStore, under the names the configs' defaults lists use."""
    store = ConfigStore.instance()
    for name, node in PRIMARY.items():
        store.store(name=f"{name}_schema", node=node)
    for (group, name), node in GROUPS.items():
        store.store(group=group, name=name, node=node)

