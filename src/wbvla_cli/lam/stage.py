"""The ``train-lam`` and ``rrg`` stages (see :mod:`wbvla_cli.stage` for the contract)."""

from __future__ import annotations

from typing import Any

from wbvla_cli.lam.config import TrainLamConfig
from wbvla_cli.lam.rrg import RrgConfig
from wbvla_cli.stage import Context, Result, Stage


class TrainLamStage(Stage[TrainLamConfig]):
    name = "train-lam"
    config = TrainLamConfig
    distributed = True

    def default_name(self, cfg: TrainLamConfig) -> str:
        return cfg.kind

    def kind(self, cfg: TrainLamConfig) -> str | None:
        return cfg.kind

    def check(self, cfg: TrainLamConfig) -> list[dict[str, Any]]:
        from wbvla_cli.data.store import store_input
        from wbvla_cli.lam.backbones import make_backbone
        from wbvla_cli.lam.data import PairBatches
        from wbvla_cli.lam.train import open_stores

        inputs = [store_input(p) for p in cfg.data]
        stores = open_stores(cfg)
        try:
            PairBatches(stores, cfg.kind, (cfg.k_min_s, cfg.k_max_s), "train", cfg.seed)
            make_backbone(cfg.backbone, cfg.image_size, cfg.patch, cfg.backbone_path)
        finally:
            for s in stores:
                s.close()
        return inputs

    def inputs(self, cfg: TrainLamConfig, prepared: Any) -> list[dict[str, Any]]:
        return list(prepared or [])

    def run(self, run, cfg: TrainLamConfig, ctx: Context) -> Result:
        from wbvla_cli.lam.train import train

        assert ctx.run_path is not None
        summary = train(run, ctx.run_path, cfg, ctx.ui, ctx.resumed, ctx.dist)
        return Result(
            summary=summary,
            json=summary,
            message=f"val RRG {summary.get('val_rrg', float('nan')):.3f}, "
            f"perplexity {summary.get('val_perplexity', float('nan')):.1f}",
        )


class RrgStage(Stage[RrgConfig]):
    name = "rrg"
    config = RrgConfig

    def check(self, cfg: RrgConfig) -> list[dict[str, Any]]:
        from wbvla_cli.lam.rrg import check

        return check(cfg)

    def inputs(self, cfg: RrgConfig, prepared: Any) -> list[dict[str, Any]]:
        return list(prepared or [])

    def run(self, run, cfg: RrgConfig, ctx: Context) -> Result:
        from wbvla_cli.lam.rrg import run_rrg

        result = run_rrg(run, cfg, ctx.ui)
        return Result(summary={"lams": result["lams"]}, json={"lams": result["lams"]}, table=result["table"])
