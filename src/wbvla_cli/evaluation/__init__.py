"""`wbvla eval-sim`: the paper's simulation protocols (App. B.4, Table 4) on the batched simulator.

:mod:`.metrics` (pure functions: reference pose, settling-phase errors, CoM sway), :mod:`.protocols`
(locomotion accuracy, CoM sway), :mod:`.report` (tables and figures), :mod:`.stage` (the eval-sim stage).
The controllers it evaluates load through :mod:`wbvla_cli.lmo.controllers`.
"""
