# GMM-GPR baseline: a GP on the mixture's means.
_target_: torchcgmm.GMMGPR
