"""The motion-primitive vocabulary every stage shares.

The paper's collection protocol (Appendix A.1) has the operator perform eight canonical locomotion
primitives toward potential manipulation goals. ``still`` marks footage without ego-motion and
``manipulate`` marks in-place manipulation clips (AgiBot World, the synthetic manipulation generator).
"""

from __future__ import annotations

from wbvla_cli.errors import ConfigError

LOCOMOTION = (
    "advance",
    "retreat",
    "sidestep-left",
    "sidestep-right",
    "turn-left",
    "turn-right",
    "squat-down",
    "stand-up",
)
STILL = "still"
MANIPULATE = "manipulate"
PRIMITIVES = LOCOMOTION + (STILL, MANIPULATE)
CODES = {p: i for i, p in enumerate(PRIMITIVES)}

_ALIASES = {
    "forward": "advance",
    "walk-forward": "advance",
    "backward": "retreat",
    "walk-backward": "retreat",
    "left": "sidestep-left",
    "right": "sidestep-right",
    "strafe-left": "sidestep-left",
    "strafe-right": "sidestep-right",
    "squat": "squat-down",
    "crouch": "squat-down",
    "rise": "stand-up",
    "standup": "stand-up",
    "stand": "still",
    "idle": "still",
    "none": "still",
    "manipulation": MANIPULATE,
}


def normalize(name: str) -> str:
    """The canonical spelling of a primitive name (case, '_' or ' ' for '-', a few common aliases)."""
    key = "-".join(str(name).strip().lower().replace("_", "-").split())
    key = _ALIASES.get(key, key)
    if key not in CODES:
        from wbvla_cli.config import suggest

        raise ConfigError(
            f"unknown primitive {name!r}{suggest(key, PRIMITIVES)}; primitives: {', '.join(PRIMITIVES)}"
        )
    return key


def code(name: str) -> int:
    return CODES[normalize(name)]
