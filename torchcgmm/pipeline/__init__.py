"""Skill-learning stages that compose in scikit-learn pipelines (thesis Chs. 6.3, 7.1).

- :class:`DTWAligner` aligns variable-length demonstrations to a reference demo with tslearn's DTW
  and prepends the reference's time stamps (``x = (t, s_t)``).
- :class:`SkillRecognizer` keeps one mixture per skill and recognises a demo by its total
  log-likelihood (Eqs. 7.1–7.2).
- :class:`LifelongSkillLearner` (Fig. 7.2): a batch phase on labelled demos, then each new demo is
  recognised, aligned to that skill's reference, absorbed with ``partial_fit`` and discarded.
"""

from ._alignment import DTWAligner
from ._lifelong import LifelongSkillLearner
from ._recognition import SkillRecognizer

__all__ = ["DTWAligner", "LifelongSkillLearner", "SkillRecognizer"]
