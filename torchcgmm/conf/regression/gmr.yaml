_target_: torchcgmm.GMR
