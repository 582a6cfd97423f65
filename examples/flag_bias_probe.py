"""Execute finetuned policies with the locomotion flags' decision moved toward moving.

    python examples/flag_bias_probe.py B[:onset|:first] eval-sim --metric tasks --task all --policy RUN ...

runs ``wbvla eval-sim ...`` with every finetuned policy choosing each axis's flag as the argmax of
log p(class) + B for the two moving classes (-1, 1) and log p(stand) for 0: a move is taken once its ensembled
probability exceeds exp(-B) times standing's, where B = 0 is the plain argmax; with ``:onset`` only on an axis
whose last executed flag stood (a move starts more readily, and stops where the argmax says), with ``:first``
only until the episode's first executed move (the first approach's onset, nothing after it). Behaviour cloning of
demonstrations that mostly stand leaves a move's onset at a quarter to a third of the probability at the tick
the operator starts it (docs/vla.md, "Scene views"); this is the run-time prior correction for that class
imbalance (logit adjustment, Menon et al., ICLR 2021), measured in docs/vla.md. The policy artifact is not
changed.
"""

from __future__ import annotations

import sys

from wbvla_cli.cli.app import main
from wbvla_cli.finetune import policy


def _with_bias(bias: float, mode: str):
    init = policy.FinetunedPolicy.__init__

    def patched(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self.flag_bias, self.flag_bias_mode = bias, mode

    return patched


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit("usage: python examples/flag_bias_probe.py B[:onset|:first] eval-sim ARGS...")
    b, _, mode = sys.argv[1].partition(":")
    try:
        bias = float(b)
    except ValueError:
        sys.exit(f"flag_bias_probe: B must be a number (got {b!r})")
    if mode not in ("", "onset", "first"):
        sys.exit(f"flag_bias_probe: the modes are ':onset' and ':first' (got {mode!r})")
    policy.FinetunedPolicy.__init__ = _with_bias(bias, mode or "always")  # type: ignore[method-assign]
    sys.argv = ["wbvla", *sys.argv[2:]]
    main()
