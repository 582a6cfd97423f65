"""Instructions for every training sample.

Manipulation clips (AgiBot World, synthetic mani) and task demonstrations carry their own. A locomotion clip
without one gets a template from its primitive and, where the generator recorded it, the goal it walks to:

==============  =========================================  ==========================================
primitive       without a goal                             with a goal ``G`` (a prop kind)
==============  =========================================  ==========================================
advance         walk forward                               walk forward to the G
retreat         step back                                  step back from the G
sidestep-left   step to the left                           step left toward the G
sidestep-right  step to the right                          step right toward the G
turn-left       turn left                                  turn left toward the G
turn-right      turn right                                 turn right toward the G
squat-down      squat down                                 squat down to the G
stand-up        stand up                                   stand up from the G
still           stand still                                stand still in front of the G
==============  =========================================  ==========================================

Video clips labelled with ``collect-ego --labels`` get their primitive's template the same way.
"""

from __future__ import annotations

from wbvla_cli.data.store import ClipInfo

TEMPLATES: dict[str, tuple[str, str]] = {
    "advance": ("walk forward", "walk forward to the {goal}"),
    "retreat": ("step back", "step back from the {goal}"),
    "sidestep-left": ("step to the left", "step left toward the {goal}"),
    "sidestep-right": ("step to the right", "step right toward the {goal}"),
    "turn-left": ("turn left", "turn left toward the {goal}"),
    "turn-right": ("turn right", "turn right toward the {goal}"),
    "squat-down": ("squat down", "squat down to the {goal}"),
    "stand-up": ("stand up", "stand up from the {goal}"),
    "still": ("stand still", "stand still in front of the {goal}"),
    "manipulate": ("use your hands", "work with the {goal}"),
}


def templated(primitive: str, goal: str | None = None) -> str:
    plain, with_goal = TEMPLATES.get(primitive, ("move", "move toward the {goal}"))
    return with_goal.format(goal=goal.replace("_", " ")) if goal else plain


def instruction_for(clip: ClipInfo, segment_attrs: dict) -> str:
    """The clip's own instruction, else the template of its primitive (and goal, when recorded)."""
    if clip.instruction.strip():
        return " ".join(clip.instruction.split())
    goal = segment_attrs.get("goal")
    kind = str(goal[0]) if isinstance(goal, (list, tuple)) and goal else None
    return templated(clip.primitive, kind)
