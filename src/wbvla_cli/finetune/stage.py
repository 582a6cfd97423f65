"""The ``finetune`` stage (see :mod:`wbvla_cli.stage`)."""

from __future__ import annotations

import json
from typing import Any

from wbvla_cli.errors import ConfigError
from wbvla_cli.finetune.config import FinetuneConfig
from wbvla_cli.stage import Context, Result, Stage


def check_vla(cfg: FinetuneConfig) -> dict[str, Any] | None:
    """The pretrained VLA's manifest entry and sidecar, or None for --vla none; a wrong run is one line."""
    if cfg.from_scratch:
        return None
    from wbvla_cli.runs import open_parent

    info = open_parent(cfg.vla, "pretrain-vla")
    meta = json.loads(info.artifact("vla.json").read_text())
    if meta.get("backbone") != "scratch":
        raise ConfigError(f"--vla {cfg.vla}: a {meta.get('backbone')!r}-backbone VLA; finetune reads the scratch "
                          "backbone so far")  # fmt: skip
    if cfg.lora_rank > 0:
        from wbvla_cli.finetune.model import check_lora_targets
        from wbvla_cli.vla.model import LatentVLA, VlaArch

        check_lora_targets(LatentVLA(VlaArch.from_json(meta["arch"])), tuple(cfg.lora_targets))
    arch = meta.get("arch") or {}
    if cfg.latent_weight > 0 and arch.get("decoding", "joint") != "joint":
        raise ConfigError(f"--latent-weight: the VLA {cfg.vla} decodes its codes {arch.get('decoding')}; the latent "
                          "cross-entropy is kept for joint-decoding VLAs")  # fmt: skip
    return {"entry": {**info.as_input(), "role": "vla"}, "image_size": int(meta["image_size"]), "meta": meta}


class FinetuneStage(Stage[FinetuneConfig]):
    """``wbvla finetune``: LoRA on the pretrained VLA and the action decoder, on task demonstrations."""

    name = "finetune"
    config = FinetuneConfig
    distributed = True

    def default_name(self, cfg: FinetuneConfig) -> str:
        return "no-lam" if cfg.from_scratch else ("lora" if cfg.lora_rank else "full")

    def check(self, cfg: FinetuneConfig) -> dict[str, Any]:
        from wbvla_cli.data.store import resolve_store_path, store_input
        from wbvla_cli.finetune.data import load
        from wbvla_cli.robots import registry

        vla = check_vla(cfg)
        paths = [str(resolve_store_path(d)) for d in cfg.data]
        demos = load(paths, cfg.grip_lead, scene=cfg.scene_weight > 0)
        registry.get(demos.robot)  # a robot wbvla knows (its arm layout names the action)
        if cfg.command_state and (demos.dagger or demos.dart):
            raise ConfigError(f"--command-state sums the flags executed, and {demos.dagger + demos.dart} "
                              "demonstration(s) executed flags other than the recorded ones (DAgger, "
                              "collect-ego --loco-noise): leave those stores out")  # fmt: skip
        levels = None
        if cfg.height_classes:  # the demonstrations hold a few stance levels to classify, before any run
            from wbvla_cli.finetune.data import height_levels

            levels = height_levels(demos)
        if vla is not None and vla["image_size"] != demos.image_size:
            raise ConfigError(f"the VLA {cfg.vla} reads {vla['image_size']}px images, the demonstrations hold "
                              f"{demos.image_size}px (collect them with --size {vla['image_size']})")  # fmt: skip
        inputs = [{**store_input(p), "role": "demos"} for p in paths] + ([vla["entry"]] if vla else [])
        if vla is not None and cfg.latent_weight > 0:  # the LAMs load and read these frames, before any run
            from wbvla_cli.finetune.latents import load_heads

            lams = load_heads(vla["meta"]["heads"], demos.image_size)
            inputs += [{"run": lam.run, "manifest_sha256": lam.manifest_sha256, "role": f"lam-{lam.head}"}
                       for lam in lams]  # fmt: skip
            return {"demos": demos, "inputs": inputs, "lams": lams, "levels": levels}
        return {"demos": demos, "inputs": inputs, "levels": levels}

    def inputs(self, cfg: FinetuneConfig, prepared: Any) -> list[dict[str, Any]]:
        return list((prepared or {}).get("inputs", []))

    def run(self, run, cfg: FinetuneConfig, ctx: Context) -> Result:
        from wbvla_cli.finetune.train import train
        from wbvla_cli.training.distributed import DistContext

        dist = ctx.dist or DistContext(device=cfg.device)
        prepared = ctx.prepared or self.check(cfg)
        summary = train(run, ctx.run_path or run.path, cfg, ctx.ui, ctx.resumed, prepared["demos"], dist,
                        prepared.get("lams"), prepared.get("levels"))  # fmt: skip
        if not dist.is_main:
            return Result(summary={}, json={})
        v = summary["val"]
        msg = (f"held-out arm L1 {v['arm_l1_rad']:.3f} rad, flag accuracy {100 * v['flag_accuracy']:.1f} %, "
               f"{summary['trainable_parameters']:,} of {summary['parameters']:,} parameters trained")  # fmt: skip
        out = {"steps": summary["steps"], "val": v, "parameters": summary["parameters"],
               "trainable_parameters": summary["trainable_parameters"], "tasks": summary["tasks"]}  # fmt: skip
        return Result(summary=summary, json=out, message=msg)
