"""The ``pretrain-vla`` stage (see :mod:`wbvla_cli.stage`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from wbvla_cli.errors import ConfigError
from wbvla_cli.stage import Context, Result, Stage
from wbvla_cli.vla.config import PretrainVlaConfig, parse_store_values

LAM_KIND = {"mani": "mani", "loco": "loco", "shared": "shared"}


def _store_keys(given: str, resolved: Path) -> set[str]:
    return {given, str(resolved), str(resolved.parent), resolved.parent.name}


def resolve_data(cfg: PretrainVlaConfig) -> dict[str, Any]:
    """Store paths (resolved), per-store weights and fractions; unknown STORE names are one-line errors."""
    from wbvla_cli.data.store import resolve_store_path

    paths = [resolve_store_path(d) for d in cfg.data]
    keys = [_store_keys(d, p) for d, p in zip(cfg.data, paths, strict=True)]
    out: dict[str, Any] = {"store_paths": [str(p) for p in paths]}
    for what, items, default in (("weight", cfg.weights, 1.0), ("fraction", cfg.fractions, 1.0)):
        values = [default] * len(paths)
        for store, v in parse_store_values(items, what).items():
            hit = [i for i, k in enumerate(keys) if store in k]
            if not hit:
                raise ConfigError(f"--{what} {store}=...: no --data store of that name")
            for i in hit:
                values[i] = v
        out[f"{what}s"] = values
    return out


def load_lams(cfg: PretrainVlaConfig, device: str = "cpu") -> list:
    from wbvla_cli.lam.train import load_lam
    from wbvla_cli.vla.labels import Lam

    lams = []
    for head, run in cfg.lam_runs().items():
        backbone, model, meta, info = load_lam(run, LAM_KIND[head], device)
        lams.append(Lam(head, backbone, model, meta, str(info.path), info.as_input()["manifest_sha256"]))
    return lams


class PretrainVlaStage(Stage[PretrainVlaConfig]):
    """``wbvla pretrain-vla``: a VLA that predicts the latent actions of both LAMs from image and instruction."""

    name = "pretrain-vla"
    config = PretrainVlaConfig
    distributed = True

    def default_name(self, cfg: PretrainVlaConfig) -> str:
        return "-".join(cfg.heads_wanted())

    def kind(self, cfg: PretrainVlaConfig) -> str | None:
        return "+".join(cfg.heads_wanted())

    def check(self, cfg: PretrainVlaConfig) -> dict[str, Any]:
        from wbvla_cli.data.store import ClipStore, store_input
        from wbvla_cli.vla.labels import plan

        data = resolve_data(cfg)
        backbone = []
        if cfg.backbone == "hf":
            from wbvla_cli import fsutil
            from wbvla_cli.vla.hf import inspect

            family = inspect(cfg.backbone_path)  # type: ignore[arg-type]
            try:
                import transformers  # noqa: F401
            except ImportError:
                raise ConfigError("--backbone hf needs transformers: pip install 'wbvla[hf]'") from None
            cfg_file = Path(cfg.backbone_path) / "config.json"  # type: ignore[arg-type]
            backbone = [{"path": str(Path(cfg.backbone_path).resolve()), "role": "backbone",  # type: ignore[arg-type]
                         "model_type": family, "config_sha256": fsutil.sha256_file(cfg_file)}]  # fmt: skip
        lams = load_lams(cfg)
        stores = [ClipStore(p) for p in data["store_paths"]]
        try:
            sizes = {(s.height, s.width) for s in stores}
            if len(sizes) > 1:
                raise ConfigError(
                    f"the stores hold frames of different sizes ({sorted(sizes)}); give stores of one size"
                )
            for lam in lams:
                side = int(lam.meta["image_size"])
                for s in stores:
                    if (s.height, s.width) != (side, side):
                        raise ConfigError(f"store {s.path} holds {s.width}x{s.height} frames; the {lam.head} LAM "
                                          f"({lam.run}) reads {side}x{side}")  # fmt: skip
            samples, _, _ = plan(stores, lams, cfg.stride)
            if not any(stores[si].clips[ci].split == "val" for si, ci, _ in samples):
                raise ConfigError("no held-out pairs: the stores have no val-split clips long enough")
        finally:
            for s in stores:
                s.close()
        return {"inputs": [*[{**store_input(p), "role": "data"} for p in data["store_paths"]],
                           *[{"run": lam.run, "stage": "train-lam", "kind": lam.meta["kind"],
                              "manifest_sha256": lam.manifest_sha256, "role": f"lam-{lam.head}"} for lam in lams],
                           *backbone]}  # fmt: skip

    def inputs(self, cfg: PretrainVlaConfig, prepared: Any) -> list[dict[str, Any]]:
        return list((prepared or {}).get("inputs", []))

    def run(self, run, cfg: PretrainVlaConfig, ctx: Context) -> Result:
        from wbvla_cli.data.store import ClipStore
        from wbvla_cli.training.distributed import DistContext
        from wbvla_cli.vla import labels as L
        from wbvla_cli.vla.train import train

        dist = ctx.dist or DistContext(device=cfg.device)
        run_path = ctx.run_path or run.path  # off rank 0 there is no Run, only its path
        data = resolve_data(cfg)
        if dist.is_main:  # rank 0 labels (or finds its cached labels), the others read the file
            lams = load_lams(cfg, dist.device)
            stores = [ClipStore(p) for p in data["store_paths"]]
            ident = L.identity(stores, lams, cfg.stride)
            labels = L.load(run_path / "labels.h5", ident)
            if labels is None:
                planned = L.plan(stores, lams, cfg.stride)
                with ctx.ui.progress("latent labels", len(planned[0])) as advance:
                    labels = L.compute(stores, lams, planned, dist.device, progress=advance)
                L.save(run_path / "labels.h5", labels, ident)
            for s in stores:
                s.close()
            data["lam_runs"] = {lam.head: lam.run for lam in lams}
        dist.barrier()
        if not dist.is_main:
            labels = L.load_any(run_path / "labels.h5")
            data["lam_runs"] = cfg.lam_runs()
        summary = train(run, run_path, cfg, ctx.ui, ctx.resumed, {**data, "labels": labels}, dist)
        if not dist.is_main:
            return Result(summary={}, json={})
        msg = ", ".join(f"c_{h} top-1 {100 * r['top1']:.1f} % (language only {100 * (r['language_only'] or 0):.1f} %)"
                        for h, r in summary["heads"].items())  # fmt: skip
        out = {"steps": summary["steps"], "heads": summary["heads"], "parameters": summary["parameters"],
               "world_size": summary["world_size"]}  # fmt: skip
        return Result(summary=summary, json=out, message=msg)
