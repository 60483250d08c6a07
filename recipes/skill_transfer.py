"""The main job, from a clone: a thin wrapper over the installed application.

    python recipes/skill_transfer.py                       # = torchcgmm-skill-transfer
    python recipes/skill_transfer.py data=lasa logger=none

See :mod:`torchcgmm.apps.skill_transfer`; its configuration is ``torchcgmm/conf/skill_transfer.yaml``.
"""

from torchcgmm.apps.skill_transfer import ConfigError, main, make_logger, prepare, run

__all__ = ["ConfigError", "main", "make_logger", "prepare", "run"]

if __name__ == "__main__":
    main()
