"""Finetuning on demonstrations with the shared harness, and the policy artifact it leaves.

Run directory (``runs/finetune/<stamp>-<name>/``)::

    policy.json          format wbvla-policy v1: image size and layout, instruction format, action layout, state
                         layout, chunk and ensembling, rates, the VLA architecture, normalisation, export mode
    policy.safetensors   the VLA (LoRA merged, or the base weights with --export adapter) and the decoder
    lora.safetensors     --export adapter: the LoRA weights alone (peft's layout), applied at load
    tokenizer.json       the instruction tokenizer (the pretrained VLA's, or one trained on the demos)
    val.json             held-out L1 (rad) of the arm targets, h* error, gripper and flag accuracy (and with
                         --scene-weight the auxiliary scene pose's errors, m and rad; with --scene-views its
                         errors on held-out views, view_xy_l1_m and view_yaw_l1_rad)
    curves.png           the training losses and held-out errors
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from wbvla_cli.contracts import ARM_DOF, CONTROL_DT, LMO_RATE_HZ, VLA_RATE_HZ
from wbvla_cli.finetune import model as M
from wbvla_cli.finetune.augment import augment
from wbvla_cli.finetune.config import FinetuneConfig
from wbvla_cli.finetune.data import (
    SCENE_DIM,
    Demos,
    clock,
    command_columns,
    command_sums,
    flag_class_weights,
    height_class,
    normalisation,
    state_columns,
    state_dim,
)
from wbvla_cli.finetune.latents import IGNORE
from wbvla_cli.training.distributed import DistContext
from wbvla_cli.training.loop import StepOutput, adamw, autocast, fit
from wbvla_cli.vla.model import LatentVLA, VlaArch
from wbvla_cli.vla.tokenizer import InstructionTokenizer

FORMAT = "wbvla-policy"
FORMAT_VERSION = 2  # 2: gripper commands classified, the gripper joints in s_t
DEFAULT_HEADS = (("mani", 4, 16), ("loco", 4, 16))  # --vla none: the pretrained VLA's default latent layout


class Encoded:
    """A demonstration set as tensors for batches: normalised state and targets, instruction ids per clip."""

    def __init__(self, demos: Demos, norm: dict[str, list[float]], tokenizer: InstructionTokenizer, chunk: int,
                 gripper_state: bool = False, codes: dict[str, list[np.ndarray]] | None = None,
                 time_state: bool = False, height_state: bool = True,
                 levels: np.ndarray | None = None, time_log: float = 0.0,
                 command_state: bool = False):  # fmt: skip
        self.d, self.chunk, self.time_state, self.time_log = demos, chunk, time_state, time_log
        # per clip the flags executed before each step, summed per axis (--command-state), or None
        self.commands = [command_sums(f) for f in demos.flags] if command_state else None
        self.norm = norm
        self.levels = levels  # the h* stance levels (--height-classes), or None
        self.codes = codes  # head -> per clip (T, tokens) latent labels (--latent-weight), or None
        self.cols = state_columns(gripper_state, height_state)
        self.s_mean, self.s_std = (np.asarray(norm[k], np.float32) for k in ("state_mean", "state_std"))
        self.r_mean, self.r_std = (np.asarray(norm[k], np.float32) for k in ("reg_mean", "reg_std"))
        self.text = tokenizer(demos.instruction)  # (clips, L)
        self.scene = bool(demos.scene)  # the auxiliary scene targets (--scene-weight)
        self._keys: list[np.ndarray] | None = None  # per clip the keyframes (--keyframe-weight), on first use
        if self.scene:
            self.sc_mean, self.sc_std = (np.asarray(norm[k], np.float32) for k in ("scene_mean", "scene_std"))

    def __call__(self, idx: np.ndarray, device: str):
        d = self.d
        images = np.stack([d.frames[c][t] for c, t in idx])
        state = np.stack([(d.state[c][t] - self.s_mean) / self.s_std for c, t in idx]).astype(np.float32)
        state = state[:, self.cols]
        if self.time_state:  # the seconds since the instruction, normalised, as the last columns of s_t
            t = np.array([t / d.fps[c] for c, t in idx], np.float64)
            state = np.concatenate([state, clock(t, self.norm, self.time_log)], 1)
        if self.commands is not None:  # then the executed flags' sums, the last columns
            sums = np.stack([self.commands[c][t] for c, t in idx])
            state = np.concatenate([state, command_columns(sums, self.norm)], 1)
        reg, grip, flags = d.targets(idx, self.chunk)
        height = (height_class(reg[..., ARM_DOF], self.levels) if self.levels is not None
                  else np.zeros(reg.shape[:2], np.int64))  # fmt: skip
        reg = (reg - self.r_mean) / self.r_std
        to = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device)  # noqa: E731
        return (to(images), to(self.text[idx[:, 0]]), to(state), to(reg.astype(np.float32)), to(grip),
                to(flags), to(height))  # fmt: skip

    def sample_weights(self, idx: np.ndarray, weight: float, device: str) -> torch.Tensor:
        """(B,) 1 + ``weight`` at the keyframes of each (clip, t) (:meth:`Demos.keyframes`), 1 elsewhere."""
        if self._keys is None:
            self._keys = [self.d.keyframes(c) for c in range(len(self.d.frames))]
        k = np.array([self._keys[c][t] for c, t in idx], np.float32)
        return torch.from_numpy(1.0 + weight * k).to(device)

    def scene_targets(self, idx: np.ndarray, device: str) -> torch.Tensor:
        """(B, SCENE_DIM) the recorded scene pose of each (clip, t), normalised."""
        x = np.stack([(self.d.scene[c][t] - self.sc_mean) / self.sc_std for c, t in idx]).astype(np.float32)
        return torch.from_numpy(x).to(device)

    def latent_labels(self, idx: np.ndarray, device: str) -> dict[str, torch.Tensor]:
        assert self.codes is not None
        return {
            h: torch.from_numpy(np.stack([c[ci][t] for ci, t in idx])).to(device)
            for h, c in self.codes.items()
        }


class EncodedViews:
    """Scene views (finetune/views.py) as tensors: images, instruction ids, the scene pose normalised by the
    demonstrations' statistics."""

    def __init__(self, views, tokenizer: InstructionTokenizer, norm: dict[str, list[float]]):
        self.sc_mean, self.sc_std = (np.asarray(norm[k], np.float32) for k in ("scene_mean", "scene_std"))
        self.images, self.text = views.images, tokenizer(views.instruction)
        self.scene = ((views.scene - self.sc_mean) / self.sc_std).astype(np.float32)

    def __len__(self) -> int:
        return len(self.images)

    def __call__(self, idx: np.ndarray, device: str):
        to = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device)  # noqa: E731
        return to(self.images[idx]), to(self.text[idx]), to(self.scene[idx])


@torch.no_grad()
def view_errors(actor: M.Actor, views: EncodedViews, device: str, batch: int = 64) -> dict[str, float]:
    """The scene head's mean error on views (physical units): m for the object's x, y, rad for the yaw."""
    actor.eval()
    err = np.zeros(SCENE_DIM)
    for i in range(0, len(views), batch):
        images, text, target = views(np.arange(i, min(i + batch, len(views))), device)
        err += ((actor.scene(images, text) - target).abs().cpu().numpy() * views.sc_std).sum(0)
    actor.train()
    n = max(len(views), 1)
    return {"view_xy_l1_m": float(err[:2].mean() / n), "view_yaw_l1_rad": float(err[2] / n)}


VAL_VIEWS = 32  # held-out views per task (layouts of seed views_seed + 1)


class FinetuneTask:
    def __init__(self, cfg: FinetuneConfig, actor: M.Actor, enc: Encoded, train_idx: np.ndarray,
                 val_idx: np.ndarray, dist: DistContext, views: EncodedViews | None = None,
                 val_views: EncodedViews | None = None):  # fmt: skip
        self.cfg, self.actor, self.enc, self.dist = cfg, actor, enc, dist
        self.train_idx, self.val_idx = train_idx, val_idx
        self.views, self.val_views = views, val_views
        self.flag_classes = (torch.from_numpy(flag_class_weights(enc.d, cfg.flag_balance)).to(dist.device)
                             if cfg.flag_balance > 0 else None)  # fmt: skip

    @property
    def model(self) -> nn.Module:
        return self.actor

    def step(self, step: int, module: nn.Module) -> StepOutput:
        rng = np.random.default_rng([self.cfg.seed, step])
        pick = rng.integers(0, len(self.train_idx), self.cfg.batch_size)
        share = np.array_split(pick, self.dist.world)[self.dist.rank]
        idx = self.train_idx[share]
        images, text, state, reg_t, grip_t, flags_t, height_t = self.enc(idx, self.dist.device)
        images = augment(images, rng, self.cfg.shift, self.cfg.color)
        keep, scene = self.cfg.latent_weight > 0, self.cfg.scene_weight > 0
        n, view_t = len(idx), None
        if self.views is not None:  # views join the batch in one pass (DDP), for the scene loss alone
            pick_v = rng.integers(0, len(self.views), max(1, self.cfg.batch_size // 2))
            v_img, v_text, view_t = self.views(np.array_split(pick_v, self.dist.world)[self.dist.rank],
                                               self.dist.device)  # fmt: skip
            images = torch.cat([images, augment(v_img, rng, self.cfg.shift, self.cfg.color)])
            text = torch.cat([text, v_text])
            state = torch.cat([state, state.new_zeros(len(v_img), state.shape[1])])
        with autocast(self.cfg.amp, self.dist.device):
            out = module(images, text, state if self.cfg.use_state else None, latents=keep, scene=scene)
        extras: dict = {}
        if keep or scene:
            out, extras = out
        if view_t is not None:  # the actions and latent codes are the demonstrations' alone
            out = tuple(o[:n] for o in out)
            if keep:
                extras["codes"] = {h: v[:n] for h, v in extras["codes"].items()}
        sample_w = (self.enc.sample_weights(idx, self.cfg.keyframe_weight, self.dist.device)
                    if self.cfg.keyframe_weight > 0 else None)  # fmt: skip
        total, parts = M.loss(out, reg_t, grip_t, flags_t, height_t, self.cfg.flag_weight, self.cfg.grip_weight,
                              self.cfg.height_weight, self.flag_classes, sample_w)  # fmt: skip
        if keep:
            from wbvla_cli.finetune.latents import ce

            lat = ce(extras["codes"], self.enc.latent_labels(idx, self.dist.device))
            total = total + self.cfg.latent_weight * lat
            parts["latent_ce"] = lat.detach()
        if scene:
            target = self.enc.scene_targets(idx, self.dist.device)
            if view_t is not None:
                target = torch.cat([target, view_t])
                parts["view_l1"] = M.scene_loss(extras["scene"][n:], view_t).detach()
            sl = M.scene_loss(extras["scene"], target)
            total = total + self.cfg.scene_weight * sl
            parts["scene_l1"] = sl.detach()
        return StepOutput(total, len(share), parts)

    def after_step(self, step: int, out: StepOutput) -> dict[str, float]:
        return {}

    def metrics(self, step: int, out: StepOutput) -> dict[str, float]:
        return {f"loss_{k}": float(v) for k, v in out.aux.items()}

    def validate(self, step: int) -> dict[str, float]:
        val = evaluate(self.actor, self.enc, self.val_idx, self.cfg, self.dist.device)
        if self.val_views is not None:
            val.update(view_errors(self.actor, self.val_views, self.dist.device))
        return {f"val_{k}": v for k, v in val.items()}


@torch.no_grad()
def evaluate(actor: M.Actor, enc: Encoded, idx: np.ndarray, cfg: FinetuneConfig, device: str,
             batch: int = 64) -> dict[str, float]:  # fmt: skip
    """Held-out errors of the first action of each chunk, in physical units; the gripper's accuracy on the
    first action, and at the chunk steps where the demonstration switches it (a closing or an opening: the
    step that decides a grasp). With h* classified, its error is that of the most likely level (what the
    policy executes) and ``height_accuracy`` the share of steps given the demonstration's level."""
    actor.eval()
    err = np.zeros(REG_SLICES_N)
    hits = grip_hits = switch_hits = height_hits = 0.0
    n = switches = 0
    latent_hits: dict[str, list[float]] = {}  # head -> [right, labelled]
    scene_err = np.zeros(SCENE_DIM)
    for i in range(0, len(idx), batch):
        images, text, state, reg_t, grip_t, flags_t, height_t = enc(idx[i : i + batch], device)
        s_t = state if cfg.use_state else None
        if enc.codes is not None or enc.scene:
            (reg, grip, flags, levels), extras = actor(images, text, s_t, latents=enc.codes is not None,
                                                       scene=enc.scene)  # fmt: skip
            if enc.codes is not None:
                for h, y in enc.latent_labels(idx[i : i + batch], device).items():
                    has = y != IGNORE
                    r = latent_hits.setdefault(h, [0.0, 0.0])
                    r[0] += float((extras["codes"][h].argmax(-1) == y)[has].sum())
                    r[1] += float(has.sum())
            if enc.scene:  # physical units: m for the object's x, y, rad for the yaw
                d = (extras["scene"] - enc.scene_targets(idx[i : i + batch], device)).abs().cpu().numpy()
                scene_err += (d * enc.sc_std).sum(0)
        else:
            reg, grip, flags, levels = actor(images, text, s_t)
        diff = (reg[:, 0] - reg_t[:, 0]).abs().cpu().numpy() * enc.r_std  # physical units
        if enc.levels is not None:  # h* as executed: the most likely level
            pick = levels[:, 0].argmax(-1).cpu().numpy()
            truth = reg_t[:, 0, ARM_DOF].cpu().numpy() * enc.r_std[ARM_DOF] + enc.r_mean[ARM_DOF]
            diff[:, ARM_DOF] = np.abs(enc.levels[pick] - truth)
            height_hits += float((pick == height_t[:, 0].cpu().numpy()).sum())
        for j, sl in enumerate(REG_SLICES.values()):
            err[j] += diff[:, sl].mean(1).sum()
        hits += float((flags[:, 0].argmax(-1) == flags_t[:, 0]).float().mean(1).sum())
        right = (grip > 0) == (grip_t > 0.5)  # (B, H, GRIPPERS)
        grip_hits += float(right[:, 0].float().mean(1).sum())
        switch = (
            grip_t[:, 1:] != grip_t[:, :-1]
        )  # (B, H-1, GRIPPERS): the command changes at chunk step i + 1
        switch_hits += float(right[:, 1:][switch].float().sum())
        switches += int(switch.sum())
        n += len(reg)
    actor.train()
    out = {k: float(err[j] / max(n, 1)) for j, k in enumerate(REG_SLICES)}
    out["flag_accuracy"] = hits / max(n, 1)
    out["gripper_accuracy"] = grip_hits / max(n, 1)
    out["gripper_switch_accuracy"] = switch_hits / max(switches, 1)
    if enc.levels is not None:
        out["height_accuracy"] = height_hits / max(n, 1)
    for h, (right, total) in latent_hits.items():  # what the VLA still predicts of its latent actions
        out[f"latent_top1_{h}"] = right / max(total, 1.0)
    if enc.scene:  # the auxiliary head: how well the view gives the object's place and the heading
        out["scene_xy_l1_m"] = float(scene_err[:2].mean() / max(n, 1))
        out["scene_yaw_l1_rad"] = float(scene_err[2] / max(n, 1))
    return out


REG_SLICES = {"arm_l1_rad": slice(0, ARM_DOF), "height_l1_m": slice(ARM_DOF, ARM_DOF + 1)}
REG_SLICES_N = len(REG_SLICES)


def build_actor(cfg: FinetuneConfig, demos: Demos, run_path: Path, run, dist: DistContext,
                levels: np.ndarray | None = None):  # fmt: skip
    """(actor, tokenizer, vla meta, peft model or None) for the pretrained VLA or --vla none; ``levels``: the
    h* stance levels the decoder classifies (--height-classes)."""
    if cfg.from_scratch:
        tok_path = run_path / "tokenizer.json"
        tokenizer = (InstructionTokenizer.load(tok_path, cfg.max_text) if tok_path.is_file()
                     else InstructionTokenizer.train(demos.instruction, cfg.vocab_size, cfg.max_text))  # fmt: skip
        arch = VlaArch(image_size=demos.image_size, patch=cfg.patch, stem=cfg.stem, width=cfg.width, depth=cfg.depth,
                       heads=cfg.heads, vocab=tokenizer.vocab_size, max_text=cfg.max_text, pad_id=tokenizer.pad_id,
                       head_tokens=DEFAULT_HEADS)  # fmt: skip
        torch.manual_seed(cfg.seed)
        vla: nn.Module = LatentVLA(arch)
        meta: dict[str, Any] = {"pretrained": None}
    else:
        from wbvla_cli.vla.train import load_vla

        vla, tokenizer, vmeta = load_vla(cfg.vla)  # type: ignore[assignment]
        arch = vla.arch  # type: ignore[assignment]
        meta = {"pretrained": str(cfg.vla), "heads": vmeta["heads"]}
        torch.manual_seed(cfg.seed)
    if dist.is_main and not (run_path / "tokenizer.json").is_file():
        with run.artifact("tokenizer.json") as tmp:
            tokenizer.save(tmp)
    for p in vla.out.parameters():  # type: ignore[union-attr]  # the code heads are not read by the decoder
        p.requires_grad_(False)
    peft_model = None
    if not cfg.from_scratch and cfg.lora_rank > 0:
        peft_model = M.add_lora(vla, cfg.lora_rank, cfg.lora_alpha, tuple(cfg.lora_targets))
    decoder = M.ActionDecoder(arch.width, cfg.decoder_width, cfg.chunk, cfg.use_state,
                              state_dim=state_dim(cfg.gripper_state, cfg.time_state, cfg.height_state,
                                                  cfg.time_log, cfg.command_state),
                              height_levels=len(levels) if levels is not None else 0,
                              scene_dim=SCENE_DIM if cfg.scene_weight > 0 else 0,
                              scene_input=cfg.scene_input)  # fmt: skip
    actor = M.Actor(vla, decoder).to(dist.device)
    # training mode matters: in eval mode with frozen weights torch's encoder layer takes its fused fast path,
    # which reads linear1/linear2 weights directly and would bypass the LoRA layers
    actor.train()
    return actor, tokenizer, arch, meta, peft_model


def train(run, run_path: Path, cfg: FinetuneConfig, ui, resumed: bool, demos: Demos,
          dist: DistContext | None = None, lams: list | None = None,
          levels: np.ndarray | None = None) -> dict[str, Any]:  # fmt: skip
    """``levels``: the h* stance levels the stage found (--height-classes), or None: h* regressed."""
    dist = dist or DistContext(device=cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    norm = normalisation(demos, cfg.time_log, cfg.command_state)
    actor, tokenizer, arch, meta, peft_model = build_actor(cfg, demos, run_path, run, dist, levels)
    if arch.image_size != demos.image_size:
        from wbvla_cli.errors import ConfigError

        raise ConfigError(
            f"the VLA reads {arch.image_size}px images, the demonstrations hold {demos.image_size}px"
        )
    codes = None
    if cfg.latent_weight > 0 and lams:  # the pretrained VLA's LAMs, loaded and checked by the stage
        from wbvla_cli.finetune.latents import label

        codes = label(demos, lams, dist.device)
    enc = Encoded(demos, norm, tokenizer, cfg.chunk, cfg.gripper_state, codes, cfg.time_state,
                  cfg.height_state, levels, cfg.time_log, cfg.command_state)  # fmt: skip
    train_idx, val_all = demos.index("train"), demos.index("val")
    if len(val_all) == 0:  # no held-out clip: score on training steps, said in val.json
        val_all = train_idx
    val_idx = val_all[np.linspace(0, len(val_all) - 1, min(cfg.val_limit, len(val_all))).astype(int)]
    views = val_views = None
    if cfg.scene_views > 0:  # labelled views off the demonstrations' paths, for the scene head (views.py)
        from wbvla_cli.finetune.views import render_views

        n_tasks = len({demos.task[c] for c in demos.train_clips()})
        with ui.progress("scene views", (cfg.scene_views + VAL_VIEWS) * n_tasks) as advance:
            views = EncodedViews(render_views(demos, cfg.scene_views, cfg.views_seed, advance=advance),
                                 tokenizer, norm)  # fmt: skip
            val_views = EncodedViews(render_views(demos, VAL_VIEWS, cfg.views_seed + 1, advance=advance),
                                     tokenizer, norm)  # fmt: skip
    loop = cfg.loop()
    opt = adamw(actor, loop, no_decay=lambda n, p: "pos" in n or "query" in n or "embed" in n or "text" in n)
    task = FinetuneTask(cfg, actor, enc, train_idx, val_idx, dist, views, val_views)
    fitted = fit(task, opt, loop, run=run, run_path=run_path, resumed=resumed, dist=dist,
                 progress=ui.progress, description="finetune")  # fmt: skip
    if not dist.is_main:
        return {}
    val = evaluate(actor, enc, val_idx, cfg, dist.device)
    if val_views is not None:
        val.update(view_errors(actor, val_views, dist.device))
    trainable = sum(p.numel() for p in actor.parameters() if p.requires_grad)
    total = sum(p.numel() for p in actor.parameters())
    write_artifacts(run, cfg, actor, peft_model, arch, meta, norm, demos, val, fitted.steps, levels)
    return {"steps": fitted.steps, "val": val, "seconds": fitted.seconds, "parameters": total,
            "trainable_parameters": trainable, "train_steps": int(len(train_idx)), "val_steps": int(len(val_idx)),
            "demos": len(demos.frames), "failed_demos_left_out": demos.failed,
            "dagger_episodes": demos.dagger, "tasks": sorted(set(demos.task)),
            "scene_views": len(views) if views is not None else 0}  # fmt: skip


def write_artifacts(run, cfg: FinetuneConfig, actor: M.Actor, peft_model, arch: VlaArch, meta, norm,
                    demos: Demos, val: dict[str, float], steps: int,
                    levels: np.ndarray | None = None) -> None:  # fmt: skip
    from peft import get_peft_model_state_dict

    from wbvla_cli.robots import registry
    from wbvla_cli.runs import save_tensors

    lora = None
    if peft_model is not None and cfg.export == "adapter":
        lora = {k: v.detach().clone() for k, v in get_peft_model_state_dict(peft_model).items()}
        peft_model.unload()  # the base weights, LoRA layers removed
    elif peft_model is not None:
        peft_model.merge_and_unload()  # LoRA folded into the weights
    state = {f"vla.{k}": v for k, v in actor.vla.state_dict().items()}
    state.update({f"decoder.{k}": v for k, v in actor.decoder.state_dict().items()})
    with run.artifact("policy.safetensors") as tmp:
        save_tensors(tmp, state)
    if lora is not None:
        with run.artifact("lora.safetensors") as tmp:
            save_tensors(tmp, lora)
    robot = registry.get(demos.robot)
    run.write_json("policy.json", {
        "format": FORMAT, "format_version": FORMAT_VERSION, "robot": demos.robot,
        "image_size": demos.image_size, "image_layout": "HWC uint8 RGB (head camera)",
        "instruction_format": "the task instruction as given, lower-cased, word-level tokens",
        "tokenizer": "tokenizer.json",
        "action_layout": {"arm": list(robot.arms), "gripper": ["left", "right"],
                          "command": ["s_x", "s_y", "s_psi", "h_star"]},
        "state_layout": {"arm_joints": list(robot.arms),
                         **({"gripper_joints": list(robot.grippers)} if cfg.gripper_state else {}),
                         **({"stance_height": "m"} if cfg.height_state else {}),
                         **({"time": "s since the instruction"} if cfg.time_state else {}),
                         **({"time_log": f"log(1 + t / {cfg.time_log} s)"} if cfg.time_log > 0 else {}),
                         **({"command_sums": "s_x, s_y, s_psi executed since the instruction, summed (ticks)"}
                            if cfg.command_state else {})}
        if cfg.use_state else None,
        "gripper_state": cfg.gripper_state, "time_state": cfg.time_state, "time_log": cfg.time_log,
        "height_state": cfg.height_state, "command_state": cfg.command_state,
        "height_levels": [round(float(x), 6) for x in levels] if levels is not None else None,
        "scene_dim": SCENE_DIM if cfg.scene_weight > 0 else 0,  # the auxiliary head's
        "scene_input": cfg.scene_input,  # the decoder reads the head's estimate
        "rates_hz": {"vla": VLA_RATE_HZ, "lmo": LMO_RATE_HZ}, "control_dt": CONTROL_DT,
        "chunk": cfg.chunk, "ensemble": cfg.ensemble, "use_state": cfg.use_state,
        "decoder_width": cfg.decoder_width, "arch": arch.to_json(), "normalisation": norm,
        "export": cfg.export if peft_model is not None else "full",
        "lora": {"rank": cfg.lora_rank, "alpha": cfg.lora_alpha, "targets": list(cfg.lora_targets)}
        if peft_model is not None else None,
        "vla": meta, "steps": steps, "tasks": sorted(set(demos.task)),
    })  # fmt: skip
    run.write_json("val.json", {"steps": steps, "val": val})
    _curves(run)


def _curves(run) -> None:
    from wbvla_cli.plotting import loss_and_val_curves

    loss_and_val_curves(run, "finetune", ["loss_l1", "loss_grip_bce", "loss_flag_ce", "loss_height_ce",
                                          "loss_latent_ce", "loss_scene_l1", "loss_view_l1"],
                        ["val_arm_l1_rad", "val_gripper_accuracy", "val_flag_accuracy", "val_latent_top1_mani",
                         "val_latent_top1_loco"],
                        ("loss", "held-out"), label=lambda k: k.split("_", 1)[1])  # fmt: skip


def load_policy(run_dir: str | Path, device: str = "cpu") -> tuple[M.Actor, InstructionTokenizer, dict]:
    """(actor, tokenizer, sidecar) of a complete finetune run, from its files alone (no pickle)."""
    from safetensors.torch import load_file

    from wbvla_cli.errors import ConfigError
    from wbvla_cli.runs import open_parent

    info = open_parent(run_dir, "finetune")
    meta = json.loads(info.artifact("policy.json").read_text())
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise ConfigError(
            f"{info.path}/policy.json is not a wbvla policy of format version {FORMAT_VERSION} "
            f"(it says {meta.get('format')} v{meta.get('format_version')}): finetune it anew"
        )
    arch = VlaArch.from_json(meta["arch"])
    vla = LatentVLA(arch)
    decoder = M.ActionDecoder(arch.width, int(meta["decoder_width"]), int(meta["chunk"]), bool(meta["use_state"]),
                              state_dim=state_dim(bool(meta["gripper_state"]), bool(meta.get("time_state")),
                                                  bool(meta.get("height_state", True)),
                                                  float(meta.get("time_log", 0.0)),
                                                  bool(meta.get("command_state", False))),
                              height_levels=len(meta.get("height_levels") or []),
                              scene_dim=int(meta.get("scene_dim", 0)),
                              scene_input=bool(meta.get("scene_input", False)))  # fmt: skip
    state = load_file(str(info.artifact("policy.safetensors")), device=device)
    vla.load_state_dict({k[4:]: v for k, v in state.items() if k.startswith("vla.")})
    decoder.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("decoder.")})
    if meta["export"] == "adapter":
        from peft import set_peft_model_state_dict

        lora = meta["lora"]
        pm = M.add_lora(vla, int(lora["rank"]), float(lora["alpha"]), tuple(lora["targets"]))
        set_peft_model_state_dict(pm, load_file(str(info.artifact("lora.safetensors")), device=device))
        # merged for inference: torch's fused encoder fast path (eval mode) would bypass unmerged LoRA layers
        vla = pm.merge_and_unload()  # type: ignore[operator]
    actor = M.Actor(vla, decoder).to(device)
    actor.eval()
    return actor, InstructionTokenizer.load(info.artifact("tokenizer.json"), arch.max_text), meta
