"""The finetuned policy: the VLA (LoRA or full finetuning) and the action decoder a_t = f(c_mani, c_loco, s_t).

The decoder follows UniVLA's design: ``chunk`` learned queries attend over the VLA's final states of the image
patches and the latent-action queries (the states that predicted c_mani and c_loco), the robot state s_t is
projected and added (``--no-state`` leaves it out), and an MLP gives per chunk step

- the regression block: 14 arm joint targets and the stance height h* (normalised by the demonstrations'
  statistics, L1 loss);
- the 2 gripper commands as open/closed (binary cross-entropy): the demonstrations' closures are binary, and a
  regression onto a bimodal target averages to a half-closed command at the moment a grasp should close;
- the locomotion flags s_x, s_y, s_psi as 3-way classes {-1, 0, 1} (cross-entropy);
- with ``--height-classes``, h* also as one of the demonstrations' stance levels (cross-entropy): the operator
  holds a few heights, and a regression that hesitates between standing and a squat commands a half squat.

With ``--scene-weight`` one more learned query attends over the same VLA states, without s_t, and a linear
head regresses the scene pose the simulator recorded (the task's object in the pelvis heading frame, the
pelvis yaw; L1 on normalised values): an auxiliary task that asks the image tokens for the geometry the
actions turn on (how far the object is, which way the robot faces it), as Levine et al. (JMLR 2016) trained
their visuomotor policy's vision layers on object poses. The recorded pose is never an input; with
``--scene-input`` the head's own estimate (detached: trained by the auxiliary loss alone) is projected and
added to the chunk queries beside s_t, so the actions can turn on an explicit estimate of the geometry the
operator's rules read, the way a state estimator feeds a controller.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from wbvla_cli.contracts import GRIPPERS
from wbvla_cli.finetune.data import FLAGS, REG_DIM, STATE_DIM

Outputs = tuple[
    torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor
]  # regression, gripper logits, flag logits, h* level logits (B, H, levels; 0 levels: h* regressed)


class ActionDecoder(nn.Module):
    def __init__(self, d_vla: int, width: int, chunk: int, use_state: bool, heads: int = 4,
                 state_dim: int = STATE_DIM - GRIPPERS, height_levels: int = 0,
                 scene_dim: int = 0, scene_input: bool = False):  # fmt: skip
        super().__init__()
        if scene_input and not scene_dim:
            raise ValueError("scene_input needs the scene head (scene_dim > 0)")
        self.chunk, self.use_state = chunk, use_state
        self.proj = nn.Linear(d_vla, width)
        self.queries = nn.Parameter(torch.randn(1, chunk, width) * 0.02)
        self.attn = nn.MultiheadAttention(width, heads, batch_first=True)
        self.state = nn.Linear(state_dim, width) if use_state else None
        self.mlp = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, 2 * width), nn.GELU(),
                                 nn.Linear(2 * width, width), nn.GELU())  # fmt: skip
        self.reg = nn.Linear(width, REG_DIM)
        self.grip = nn.Linear(width, GRIPPERS)
        self.flags = nn.Linear(width, FLAGS * 3)
        self.height = nn.Linear(width, height_levels) if height_levels else None
        self.scene_query = nn.Parameter(torch.randn(1, 1, width) * 0.02) if scene_dim else None
        self.scene_head = (nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width), nn.GELU(),
                                         nn.Linear(width, scene_dim)) if scene_dim else None)  # fmt: skip
        self.scene_in = nn.Linear(scene_dim, width) if scene_input else None

    def _scene(self, kv: torch.Tensor) -> torch.Tensor:
        """The auxiliary scene pose (B, scene_dim), normalised, from the projected VLA states ``kv``: the image
        and latent states alone (no s_t), so the geometry has to come from the view."""
        if self.scene_query is None or self.scene_head is None:
            raise ValueError("this decoder has no scene head (finetune without --scene-weight)")
        q = self.scene_query.expand(kv.shape[0], -1, -1)
        pooled, _ = self.attn(q, kv, kv, need_weights=False)
        return self.scene_head(pooled[:, 0] + q[:, 0])

    def forward(self, states: torch.Tensor, s_t: torch.Tensor | None, with_scene: bool = False):
        """states (B, S, d_vla), s_t (B, state_dim) normalised -> reg (B, H, REG_DIM), gripper logits
        (B, H, GRIPPERS), flag logits (B, H, 3, 3), h* level logits (B, H, levels); with ``with_scene`` the pair
        (those, the scene pose estimate (B, scene_dim)) from the same pass."""
        kv = self.proj(states)
        q = self.queries.expand(states.shape[0], -1, -1)
        pooled, _ = self.attn(q, kv, kv, need_weights=False)
        h = pooled + q
        if self.state is not None and s_t is not None:
            h = h + self.state(s_t).unsqueeze(1)
        est = self._scene(kv) if with_scene or self.scene_in is not None else None
        if (
            self.scene_in is not None and est is not None
        ):  # the decoder's own estimate, as an estimator's output
            h = h + self.scene_in(est.detach()).unsqueeze(1)
        h = h + self.mlp(h)
        levels = self.height(h) if self.height is not None else h.new_zeros(*h.shape[:2], 0)
        out = (self.reg(h), self.grip(h), self.flags(h).view(*h.shape[:2], FLAGS, 3), levels)
        return (out, est) if with_scene else out


class Actor(nn.Module):
    """VLA + decoder: images (B, H, W, 3) uint8, instruction ids (B, L), s_t (B, state_dim) normalised."""

    def __init__(self, vla: nn.Module, decoder: ActionDecoder):
        super().__init__()
        self.vla: Any = vla  # a LatentVLA (LoRA layers injected in place, or merged)
        self.decoder = decoder

    def scene(self, images: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        """The scene head's estimate alone (B, scene_dim), normalised: it reads the view and the instruction,
        never s_t, so nothing of the action pass is needed."""
        return self.decoder._scene(self.decoder.proj(self.vla.action_states(images, text)))

    def forward(self, images: torch.Tensor, text: torch.Tensor, s_t: torch.Tensor | None, latents: bool = False,
                scene: bool = False):  # fmt: skip
        """The decoder's outputs; with ``latents`` or ``scene`` the pair (outputs, extras), extras holding
        the VLA's code logits per head from the same pass (``codes``; a joint-decoding VLA: the queries' states
        are the ones the decoder reads) and the auxiliary scene pose (``scene``, B x scene_dim normalised)."""
        if not latents and not scene:
            return self.decoder(self.vla.action_states(images, text), s_t)
        extras: dict[str, Any] = {}
        if latents:
            h = self.vla.hidden(images, text)
            states = self.vla.decoder_states(h)
            extras["codes"] = self.vla.code_logits(h)
        else:
            states = self.vla.action_states(images, text)
        if not scene:
            return self.decoder(states, s_t), extras
        out, extras["scene"] = self.decoder(states, s_t, with_scene=True)
        return out, extras


def _mean(x: torch.Tensor, sample_w: torch.Tensor | None) -> torch.Tensor:
    """The mean of per-element losses (B, ...); with ``sample_w`` (B,) a mean weighted per sample."""
    if sample_w is None:
        return x.mean()
    per = x.flatten(1).mean(1)
    return (per * sample_w).sum() / sample_w.sum().clamp_min(1e-12)


def loss(out: Outputs, reg_t: torch.Tensor, grip_t: torch.Tensor, flags_t: torch.Tensor, height_t: torch.Tensor,
         flag_weight: float, grip_weight: float,
         height_weight: float = 1.0,
         flag_classes: torch.Tensor | None = None,
         sample_w: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:  # fmt: skip
    """``height_t`` (B, H) int64: the h* level of each chunk step (read only when the decoder classifies h*);
    ``flag_classes`` (FLAGS, 3): a weight per flag class (``--flag-balance``), None: unweighted;
    ``sample_w`` (B,): a weight per sample on every term (``--keyframe-weight``), None: all alike."""
    reg, grip, flags, levels = out
    l1 = _mean(F.l1_loss(reg.float(), reg_t, reduction="none"), sample_w)
    bce = _mean(F.binary_cross_entropy_with_logits(grip.float(), grip_t, reduction="none"), sample_w)
    per = F.cross_entropy(flags.float().flatten(0, 2), flags_t.flatten(), reduction="none").view(
        flags_t.shape
    )
    if flag_classes is None:
        ce = _mean(per, sample_w)
    else:  # each label's cross-entropy weighted by its class's weight on its axis, a weighted mean
        w = flag_classes[torch.arange(flags_t.shape[-1], device=flags_t.device), flags_t]
        if sample_w is not None:
            w = w * sample_w.view(-1, *([1] * (w.dim() - 1)))
        ce = (per * w).sum() / w.sum().clamp_min(1e-12)
    total = l1 + grip_weight * bce + flag_weight * ce
    parts = {"l1": l1.detach(), "grip_bce": bce.detach(), "flag_ce": ce.detach()}
    if levels.shape[-1]:
        hce = F.cross_entropy(levels.float().flatten(0, 1), height_t.flatten(), reduction="none")
        hce = _mean(hce.view(height_t.shape), sample_w)
        total = total + height_weight * hce
        parts["height_ce"] = hce.detach()
    return total, parts


def scene_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L1 between the predicted and the recorded scene pose (both normalised), the auxiliary loss."""
    return F.l1_loss(pred.float(), target)


def check_lora_targets(vla: nn.Module, targets: tuple[str, ...]) -> None:
    """Every target names linear layers of ``vla`` that LoRA can wrap (torch's attention reads its output
    projection fused, so ``out_proj`` is not one); a one-line ConfigError otherwise."""
    from wbvla_cli.errors import ConfigError

    names = {n.rsplit(".", 1)[-1] for n, m in vla.named_modules()
             if isinstance(m, nn.Linear) and not n.endswith("self_attn.out_proj")}  # fmt: skip
    missing = [t for t in targets if t not in names]
    if missing:
        raise ConfigError(f"--lora-target {missing[0]}: no linear layer of that name in the VLA "
                          f"(linear layers: {', '.join(sorted(names))})")  # fmt: skip


def add_lora(vla: nn.Module, rank: int, alpha: float, targets: tuple[str, ...]) -> nn.Module:
    """Inject LoRA adapters (peft) into ``vla`` in place and freeze the rest of it; returns the PeftModel."""
    from peft import LoraConfig, get_peft_model

    check_lora_targets(vla, targets)
    return get_peft_model(
        vla,
        LoraConfig(
            r=rank,
            lora_alpha=alpha,  # type: ignore[arg-type]
            target_modules=list(targets),
            lora_dropout=0.0,
        ),
    )
