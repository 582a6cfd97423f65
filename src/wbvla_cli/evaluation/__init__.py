"""`wbvla eval-sim`: the paper's simulation protocols (App. B.4, Table 4) on the batched simulator.

:mod:`.metrics` (pure functions: reference pose, settling-phase errors, CoM sway), :mod:`.policies` (built-in
and exported controllers behind one interface), :mod:`.protocols` (locomotion accuracy, CoM sway),
:mod:`.report` (tables and figures).
"""
