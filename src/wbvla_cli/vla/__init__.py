"""The VLA: latent-action pretraining (``pretrain-vla``, paper Sec. 3.1 and App. A.1).

:mod:`.labels` (both LAMs label every (o_t, o_t+k) pair, cached), :mod:`.instructions` (templated instructions
for clips without one), :mod:`.tokenizer` (a word-level tokenizer trained on the corpus), :mod:`.data`
(balanced, weighted and fractional sampling across stores), :mod:`.model` (vision transformer, instruction
tokens and latent queries in one trunk), :mod:`.train` (the harness task, held-out evaluation with its
baselines), :mod:`.stage` (the stage contract).
"""
