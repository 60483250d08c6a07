"""Rerun logging of every stage of skill transfer (lazy import: needs the ``viz`` extra).

:class:`RerunLogger` writes a ``.rrd`` file (or streams to a viewer). Estimators accept one as
``logger=``: :class:`~torchcgmm.CurvedGaussianMixture` and the other mixtures then log their
log-likelihood per EM iteration and per ``partial_fit`` call; with ``logger=None`` (the default)
nothing is computed or imported. The recipe ``recipes/skill_transfer.py`` logs the stages:

==========================================  =====================  ===============================
entity path                                 timeline               what
==========================================  =====================  ===============================
``skills/{s}/demos/raw/{i}``                —                      hand path of demo i (LineStrips3D)
``skills/{s}/demos/aligned/{i}``            —                      hand path after DTW
``skills/{s}/model/axes``                   —                      each component's curved axis
``skills/{s}/model/outlines``               —                      2-σ iso-density outline per component
``skills/{s}/em/log_likelihood``            ``em_iteration``       mean log-likelihood (Scalars)
``skills/{s}/incremental/log_likelihood``   ``incremental_sample`` mean log-likelihood of the batch
``recognition/scores``                      —                      score matrix (Tensor) + labels
``skills/{s}/reference/hand``               —                      CGMR hand path (and elbow)
``skills/{s}/robot/skeleton``               ``robot_step``         Sawyer joint origins from FK
``skills/{s}/robot/{ee,elbow}_{target,achieved}``  ``robot_step``  targets vs achieved points
``skills/{s}/robot/errors/*``               ``robot_step``         IK errors (Scalars)
==========================================  =====================  ===============================
"""

from ._rerun import SKILL_ROOT, RerunLogger, component_curves, read_rrd_entities, skill_entity

__all__ = ["SKILL_ROOT", "RerunLogger", "component_curves", "read_rrd_entities", "skill_entity"]
