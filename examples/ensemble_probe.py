"""Execute finetuned policies with another temporal-ensembling decay m than the one they were trained with.

    python examples/ensemble_probe.py M[:MF] eval-sim --metric tasks --task all --policy RUN ...

runs ``wbvla eval-sim ...`` with every finetuned policy's m set to M (weights exp(-m i) over the predictions
for a tick, i = 0 the oldest: m = 0 averages them evenly, m < 0 weighs the newest most), and with ``:MF`` the
locomotion flags' decay set to MF apart (the arms, grippers and h* keep M). The measurement behind docs/vla.md's
ensembling tables; the policy artifact is not changed.
"""

from __future__ import annotations

import sys

from wbvla_cli.cli.app import main
from wbvla_cli.finetune import policy


def _with_decay(m: float, m_flags: float | None = None):
    init = policy.FinetunedPolicy.__init__

    def patched(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self.m = m
        self.m_flags = m if m_flags is None else m_flags

    return patched


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit("usage: python examples/ensemble_probe.py M[:MF] eval-sim ARGS...")
    m, _, mf = sys.argv[1].partition(":")
    policy.FinetunedPolicy.__init__ = _with_decay(float(m), float(mf) if mf else None)  # type: ignore[method-assign]
    sys.argv = ["wbvla", *sys.argv[2:]]
    main()
