"""Left-right mirror symmetry of observations and actions, for rsl-rl's symmetry augmentation.

Joint mirroring is derived from the model: joint ``left_*`` pairs with ``right_*``; a rotation theta about
axis a on one side maps to a rotation about -M a on the other (angular quantities are pseudovectors; M is
the reflection y -> -y). With b the partner's axis, the sign is ``b . (-M a)`` (+1 or -1). A robot whose
paired axes are not mirror images has no symmetry (``mirror_of`` raises), and training runs without it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wbvla_cli.errors import ConfigError

M = np.diag([1.0, -1.0, 1.0])


def _partner(name: str) -> str:
    for a, b in (
        ("left", "right"),
        ("right", "left"),
        ("Left", "Right"),
        ("Right", "Left"),
        ("l_", "r_"),
        ("r_", "l_"),
    ):
        if a in name:
            return name.replace(a, b, 1)
    return name


def joint_mirror(model, joints: tuple[str, ...] | list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(perm, sign) with mirrored[:, i] = sign[i] * x[:, perm[i]] for joint-space vectors in ``joints`` order."""
    index = {j: i for i, j in enumerate(joints)}
    perm = np.zeros(len(joints), dtype=np.int64)
    sign = np.ones(len(joints))
    for i, j in enumerate(joints):
        p = _partner(j)
        if p not in index:
            raise ConfigError(f"joint '{j}' has no mirror partner '{p}'")
        a = model.jnt_axis[model.joint(j).id]
        b = model.jnt_axis[model.joint(p).id]
        s = float(b @ (-M @ a))
        if abs(abs(s) - 1.0) > 1e-3:
            raise ConfigError(f"joints '{j}' and '{p}' are not mirror images (axis dot {s:.3f})")
        perm[i] = index[p]
        sign[i] = np.sign(s)
    return perm, sign


@dataclass
class Mirror:
    """Index permutations and signs of the actor ('policy') and critic ('privileged') groups and actions."""

    policy_perm: np.ndarray
    policy_sign: np.ndarray
    privileged_perm: np.ndarray
    privileged_sign: np.ndarray
    action_perm: np.ndarray
    action_sign: np.ndarray

    def _torch(self, device="cpu"):
        """The permutations and signs as tensors on ``device`` (made once per device)."""
        import torch

        cache = self.__dict__.setdefault("_t", {})
        key = str(device)
        if key not in cache:
            cache[key] = {k: torch.as_tensor(getattr(self, k), dtype=torch.long if k.endswith("perm") else torch.float32,
                                             device=device)
                          for k in ("policy_perm", "policy_sign", "privileged_perm", "privileged_sign", "action_perm", "action_sign")}  # fmt: skip
        return cache[key]


def apply(x, perm, sign):
    return x[:, perm] * sign


def augment(env, obs=None, actions=None):
    """rsl-rl ``data_augmentation_func``: returns (obs, actions) with mirrored copies appended on the batch axis."""
    import torch
    from tensordict import TensorDict

    ref = obs["policy"] if obs is not None else actions
    t = env.mirror._torch(ref.device)
    out_obs = None
    if obs is not None:
        groups = {}
        for key in obs.keys():
            x = obs[key]
            if key == "policy":
                m = apply(x, t["policy_perm"], t["policy_sign"])
            elif key == "privileged":
                m = apply(x, t["privileged_perm"], t["privileged_sign"])
            else:  # pragma: no cover - the env has only these groups
                raise KeyError(key)
            groups[key] = torch.cat([x, m], dim=0)
        out_obs = TensorDict(groups, batch_size=[obs.batch_size[0] * 2], device=obs.device)
    out_act = None
    if actions is not None:
        out_act = torch.cat([actions, apply(actions, t["action_perm"], t["action_sign"])], dim=0)
    return out_obs, out_act
