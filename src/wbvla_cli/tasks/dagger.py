"""DAgger's data collection (Ross, Gordon and Bagnell 2011): a learner drives, the operator labels.

A finetuned policy that stalls where its demonstrations never went (docs/vla.md: it raises the arms and stands
where the operator walks on) needs labels in the states it visits itself, which demonstrations of the
operator alone do not contain. :class:`MixedControl` runs the scripted teleoperator and a learner (a
``finetune`` run) side by side at the policy rate: every tick both act, the operator's action is what is
recorded, and what is executed is the learner's, except in blocks of ``block_s`` seconds drawn with
probability ``beta`` where the operator's is (the beta-mixture of DAgger; beta = 1 records plain
demonstrations, beta = 0 lets the learner drive throughout). The operator's phases go on from the world
state, so the operator's blocks carry the episode on from wherever the learner left it, and the learner's
blocks show its own mistakes with the operator's corrections as labels.

The learner acts every tick, in the operator's blocks too, so that its action chunks and their temporal
ensemble stay those of an uninterrupted run; it sees only a robot's observation (head RGB, proprioception,
instruction), as in the evaluation.
"""

from __future__ import annotations

import numpy as np

from wbvla_cli.contracts import PrivilegedObservation, WholeBodyAction
from wbvla_cli.errors import ConfigError
from wbvla_cli.tasks.episode import POLICY_HZ, episode_start


class MixedControl:
    """The operator's labels, the learner's (or in operator blocks the operator's) execution."""

    name = "dagger"
    needs_image = True
    privileged = True

    def __init__(self, operator, learner, beta: float, block_s: float, rng: np.random.Generator,
                 image_size: int):  # fmt: skip
        if not 0.0 <= beta <= 1.0:
            raise ConfigError(f"the operator's share of the driving must lie in [0, 1] (got {beta})")
        if block_s <= 0:
            raise ConfigError(f"the driving blocks must be longer than 0 s (got {block_s})")
        self.operator, self.learner, self.beta = operator, learner, float(beta)
        self.block = max(1, int(round(block_s * POLICY_HZ)))
        self.rng, self.image_size = rng, int(image_size)
        self.executed: WholeBodyAction | None = None
        self.driver: list[int] = []  # per tick: 1 the learner drove, 0 the operator

    def reset_privileged(self, world, executor) -> None:
        self.operator.reset_privileged(world, executor)
        self.learner.reset(episode_start(world, self.image_size))
        self.k, self.learner_drives, self.driver = 0, True, []

    def act(self, obs: PrivilegedObservation) -> WholeBodyAction:
        label = WholeBodyAction.coerce(self.operator.act(obs))
        mine = WholeBodyAction.coerce(self.learner.act(obs.robot))
        if self.k % self.block == 0:
            self.learner_drives = bool(self.rng.random() >= self.beta)
        self.k += 1
        self.executed = mine if self.learner_drives else label
        if not self.learner_drives and hasattr(self.learner, "executed_instead"):
            # the learner's own record of what was executed (--command-state): the operator's flags, not its own
            self.learner.executed_instead(mine, label)
        self.driver.append(int(self.learner_drives))
        return label
