"""The ``train-lmo`` stage (see :mod:`wbvla_cli.stage`); the training itself is :mod:`wbvla_cli.lmo.train`."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from wbvla_cli.errors import ConfigError, RunError
from wbvla_cli.lmo.config import TrainLmoConfig
from wbvla_cli.runs import Run
from wbvla_cli.stage import Context, Result, Stage


class TrainLmoStage(Stage[TrainLmoConfig]):
    """``wbvla train-lmo``: PPO for the LMO controller (or its baseline and ablations), exported."""

    name = "train-lmo"
    config = TrainLmoConfig
    distributed = True  # under torchrun: every process its own environments, gradients averaged

    def overrides(self, given: Mapping[str, Any]) -> dict[str, Any]:
        g = dict(given)
        stage, stages = g.pop("stage", None), g.pop("stages", None)
        g["stages"] = _stages(stage, stages)
        return g

    def default_name(self, cfg: TrainLmoConfig) -> str:
        return f"{Path(cfg.robot).name}-{cfg.controller}"

    def kind(self, cfg: TrainLmoConfig) -> str | None:
        return cfg.controller

    def check(self, cfg: TrainLmoConfig) -> Path | None:
        """Robot, arm clips and --init checked before any run exists; the --init model (or None)."""
        from wbvla_cli.lmo.arm_motion import read_clip_file
        from wbvla_cli.robots import registry
        from wbvla_cli.runs import open_parent

        spec = registry.get(cfg.robot)
        if cfg.backend == "warp":
            from wbvla_cli.sim.warp_backend import require_warp

            require_warp()
        if cfg.arm_motion:
            read_clip_file(cfg.arm_motion, width=len(spec.arms))
        if cfg.init:
            try:
                info = open_parent(cfg.init, "train-lmo")
            except RunError as e:
                raise RunError(f"--init {e}") from None
            from wbvla_cli.lmo.train import check_init

            return check_init(info, cfg)
        return None

    def inputs(self, cfg: TrainLmoConfig, prepared: Any) -> list[dict[str, Any]]:
        from wbvla_cli.fsutil import sha256_file
        from wbvla_cli.runs import open_parent

        out = []
        if cfg.init:
            out.append({**open_parent(cfg.init, "train-lmo").as_input(), "role": "init"})
        if cfg.arm_motion:
            out.append(
                {"file": cfg.arm_motion, "sha256": sha256_file(Path(cfg.arm_motion)), "role": "arm-motion"}
            )
        return out

    def run(self, run: Run, cfg: TrainLmoConfig, ctx: Context) -> Result:
        from wbvla_cli.lmo.train import train

        dist = ctx.dist
        init = ctx.prepared
        if init is None and cfg.init and dist is not None and not dist.is_main:
            init = self.check(cfg)  # rank 0 checked it; the others find the same model
        summary = train(run, cfg, ctx.ui, ctx.resumed, init, dist, ctx.run_path)
        if dist is not None and not dist.is_main:
            return Result(summary={}, json={})
        final = summary["stages"][str(max(cfg.stages))].get("final", {})
        msg = f"{summary['env_steps']} env steps; " + ", ".join(f"{k}={v:.3g}" for k, v in final.items())
        return Result(summary=summary, json=summary, message=msg)


def _stages(stage: int | None, stages: str | None) -> list[int] | None:
    """--stage N or --stages 1,2 -> the stage list (None when neither is given)."""
    if stage is None and stages is None:
        return None
    if stages is not None:
        try:
            out = [int(s) for s in stages.split(",") if s.strip()]
        except ValueError:
            raise ConfigError(
                f"--stages must be a comma-separated list such as 1,2 (got {stages!r})"
            ) from None
        if stage is not None and out != [stage]:
            raise ConfigError("give --stage or --stages, not both")
        return out
    return [int(stage)] if stage is not None else None
