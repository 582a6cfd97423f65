"""The training harness the learned stages share: the process group (:mod:`.distributed`) and the
optimisation loop with its schedule, checkpoints, NaN stop and budget (:mod:`.loop`)."""
