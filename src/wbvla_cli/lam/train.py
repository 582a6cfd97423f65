"""Training a latent action model, on one process or under ``torchrun`` (DDP).

Run directory (``runs/train-lam/<stamp>-<name>/``)::

    lam.safetensors   final weights (model only)
    lam.json          format wbvla-lam v1: kind, backbone, image size, architecture, frame gap, code statistics
    curves.png        losses, batch and validation RRG, perplexity and code usage
    metrics.jsonl     one line per logged step
    checkpoints/      weights + optimizer state (safetensors) and the step, every --checkpoint-every steps

Under DDP every rank builds the same model from the seed, reads its slice of the same global batch
(:mod:`wbvla_cli.lam.data`), and all-reduces code usage; dead-code restarts draw from the all-gathered
encoder outputs, so N processes train the same weights as one (tested with gloo and 2 processes).
Rank 0 alone writes.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wbvla_cli.data.store import ClipStore
from wbvla_cli.errors import ConfigError
from wbvla_cli.lam.backbones import make_backbone
from wbvla_cli.lam.config import TrainLamConfig
from wbvla_cli.lam.data import PairBatches, eval_pairs
from wbvla_cli.lam.model import LamArch, LatentActionModel, code_stats, vq_loss
from wbvla_cli.training.distributed import DistContext
from wbvla_cli.training.loop import NanLoss, StepOutput, adamw, autocast, fit

__all__ = ["NanLoss", "LamTask", "train", "load_lam", "evaluate", "rrg"]

FORMAT = "wbvla-lam"
FORMAT_VERSION = 1


def open_stores(cfg: TrainLamConfig) -> list[ClipStore]:
    stores = []
    for p in cfg.data:
        s = ClipStore(p)
        if (s.height, s.width) != (cfg.image_size, cfg.image_size):
            raise ConfigError(
                f"store {s.path} holds {s.width}x{s.height} frames; this run's --image-size is {cfg.image_size}"
            )
        stores.append(s)
    return stores


def build_model(cfg: TrainLamConfig, device: str) -> tuple[torch.nn.Module, LatentActionModel]:
    backbone = make_backbone(cfg.backbone, cfg.image_size, cfg.patch, cfg.backbone_path).to(device)
    arch = LamArch(
        token_dim=backbone.token_dim,
        num_tokens=backbone.num_tokens,
        width=cfg.width,
        depth=cfg.depth,
        decoder_depth=cfg.decoder_depth,
        heads=cfg.heads,
        latent_tokens=cfg.latent_tokens,
        codebook_size=cfg.codebook_size,
        code_dim=cfg.code_dim,
    )
    torch.manual_seed(cfg.seed)  # the same initial weights on every rank
    return backbone, LatentActionModel(arch).to(device)


def restart_dead_codes(model: LatentActionModel, z_all: torch.Tensor, seed: int, step: int) -> int:
    """Codes unused since the last check move onto encoder outputs of the global batch."""
    vq = model.vq
    dead = (vq.usage == 0).nonzero().flatten()
    if len(dead):
        g = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(step))
        flat = z_all.detach().reshape(-1, z_all.shape[-1]).float().cpu()
        pick = torch.randint(len(flat), (len(dead),), generator=g)
        noise = torch.randn(len(dead), flat.shape[1], generator=g) * 0.01
        with torch.no_grad():
            vq.codebook[dead] = (flat[pick] + noise).to(vq.codebook.device, vq.codebook.dtype)
    vq.usage.zero_()
    return len(dead)


@torch.no_grad()
def evaluate(
    backbone,
    model: LatentActionModel,
    stores: list[ClipStore],
    pairs: list[tuple[int, int, int, int]],
    device: str,
    batch: int = 64,
) -> dict[str, Any]:
    """Summed squared errors of the copy baseline and the reconstruction, per pair; and the codes."""
    model.eval()
    base, recon, codes = [], [], []
    for i in range(0, len(pairs), batch):
        chunk = pairs[i : i + batch]
        a, b = [], []
        for si, clip, t, k in chunk:
            fa, fb = stores[si].read_pair(clip, t, k)
            a.append(fa)
            b.append(fb)
        x_t = backbone(torch.from_numpy(np.stack(a)).to(device))
        x_tk = backbone(torch.from_numpy(np.stack(b)).to(device))
        out = model(x_t, x_tk)
        base.append(((x_t - x_tk) ** 2).mean(dim=(1, 2)).cpu())
        recon.append(((out["pred"] - x_tk) ** 2).mean(dim=(1, 2)).cpu())
        codes.append(out["codes"].cpu())
    model.train()
    if not base:
        return {
            "base": np.zeros(0),
            "recon": np.zeros(0),
            "codes": np.zeros((0, model.arch.latent_tokens), int),
        }
    return {
        "base": torch.cat(base).double().numpy(),
        "recon": torch.cat(recon).double().numpy(),
        "codes": torch.cat(codes).numpy(),
    }


def rrg(base: np.ndarray, recon: np.ndarray) -> float:
    """(MSE_base - MSE_recon) / MSE_base over a set of pairs (means over pairs); NaN without pairs."""
    b = float(np.mean(base)) if len(base) else 0.0
    return (b - float(np.mean(recon))) / b if b > 0 else float("nan")


def val_pairs(
    cfg: TrainLamConfig, stores: list[ClipStore], limit: int = 256
) -> list[tuple[int, int, int, int]]:
    k = 0.5 * (cfg.k_min_s + cfg.k_max_s)
    out: list[tuple[int, int, int, int]] = []
    for si, s in enumerate(stores):
        domain = None if cfg.kind == "shared" else cfg.kind
        ids = s.select(split="val", domain=domain)
        out.extend((si, c, t, kk) for c, t, kk in eval_pairs(s, ids, k, per_clip=4))
    rng = np.random.default_rng(0)
    if len(out) > limit:
        out = [out[i] for i in sorted(rng.choice(len(out), limit, replace=False))]
    return out


class LamTask:
    """One LAM training step for the harness: backbone features of (o_t, o_t+k), the VQ-VAE forward pass
    and loss; after the optimiser step, code usage summed over ranks and dead-code restarts."""

    def __init__(self, cfg: TrainLamConfig, backbone, model: LatentActionModel, batches: PairBatches,
                 stores: list[ClipStore], vpairs: list, dist: DistContext):  # fmt: skip
        self.cfg, self.backbone, self.model = cfg, backbone, model
        self.batches, self.stores, self.vpairs, self.dist = batches, stores, vpairs, dist

    def step(self, step: int, module: torch.nn.Module) -> StepOutput:
        cfg, dev = self.cfg, self.dist.device
        pairs = self.batches.batch(step, cfg.batch_size, self.dist.rank, self.dist.world)
        x_t = self.backbone(pairs.o_t.to(dev))
        x_tk = self.backbone(pairs.o_tk.to(dev))
        with autocast(cfg.amp, dev):
            out = module(x_t, x_tk)
        out = {k: (v.float() if v.is_floating_point() else v) for k, v in out.items()}
        losses = vq_loss(out, x_tk, cfg.codebook_weight, cfg.commitment_weight)
        return StepOutput(losses["loss"], cfg.batch_size, (x_t, x_tk, out, losses))

    def after_step(self, step: int, o: StepOutput) -> dict[str, float]:
        cfg, out = self.cfg, o.aux[2]
        counts = torch.bincount(out["codes"].reshape(-1), minlength=cfg.codebook_size).float()
        self.model.vq.usage += self.dist.all_reduce_sum(counts).to(self.model.vq.usage.device)
        restarted = 0
        if cfg.restart_every and (step + 1) % cfg.restart_every == 0:
            z_all = self.dist.all_gather_cat(out["z"].detach())
            restarted = restart_dead_codes(self.model, z_all, cfg.seed, step)
        return {"restarted": restarted}

    def metrics(self, step: int, o: StepOutput) -> dict[str, float]:
        x_t, x_tk, out, losses = o.aux
        with torch.no_grad():
            base = float(((x_t - x_tk) ** 2).mean())
        mse = float(losses["mse"].detach())
        ppl, used = code_stats(out["codes"], self.cfg.codebook_size)
        return {
            "loss": float(losses["loss"].detach()),
            "mse": mse,
            "base_mse": base,
            "rrg_batch": (base - mse) / base if base > 0 else 0.0,
            "codebook": float(losses["codebook"].detach()),
            "commit": float(losses["commit"].detach()),
            "perplexity": ppl,
            "code_usage": used,
        }

    def validate(self, step: int) -> dict[str, float]:
        if not self.vpairs:
            return {}
        ev = evaluate(self.backbone, self.model, self.stores, self.vpairs, self.dist.device)
        return {"val_rrg": rrg(ev["base"], ev["recon"])}


def train(
    run, run_path: Path, cfg: TrainLamConfig, ui, resumed: bool, dist: DistContext | None = None
) -> dict[str, Any]:
    """Train; ``run`` is the Run on rank 0 and None elsewhere (``run_path`` is known to every rank)."""
    dist = dist or DistContext(device=cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    if cfg.batch_size % dist.world:
        raise ConfigError(
            f"--batch-size {cfg.batch_size} must be divisible by the {dist.world} DDP processes"
        )
    stores = open_stores(cfg)
    batches = PairBatches(stores, cfg.kind, (cfg.k_min_s, cfg.k_max_s), "train", cfg.seed)
    vpairs = val_pairs(cfg, stores)
    backbone, model = build_model(cfg, dist.device)
    loop = cfg.loop()
    opt = adamw(model, loop, no_decay=lambda n, p: "codebook" in n)
    task = LamTask(cfg, backbone, model, batches, stores, vpairs, dist)
    fitted = fit(task, opt, loop, run=run, run_path=run_path, resumed=resumed, dist=dist,
                 progress=ui.progress, description=f"train-lam {cfg.kind}")  # fmt: skip
    summary: dict[str, Any] = {}
    if dist.is_main:
        ev = evaluate(backbone, model, stores, vpairs, dist.device) if vpairs else None
        val = rrg(ev["base"], ev["recon"]) if ev is not None else float("nan")
        ppl, used = (
            code_stats(torch.from_numpy(ev["codes"]), cfg.codebook_size)
            if ev is not None and len(ev["codes"])
            else (0.0, 0.0)
        )
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "kind": cfg.kind,
            "backbone": cfg.backbone,
            "backbone_path": cfg.backbone_path,
            "image_size": cfg.image_size,
            "patch": cfg.patch,
            "arch": asdict(model.arch),
            "k_seconds": [cfg.k_min_s, cfg.k_max_s],
            "steps": fitted.steps,
            "val_rrg": val,
            "val_perplexity": ppl,
            "val_code_usage": used,
            "data": [str(s.path) for s in stores],
        }
        from wbvla_cli.runs import save_tensors

        with run.artifact("lam.safetensors") as tmp:
            save_tensors(tmp, dict(model.state_dict()))
        run.write_json("lam.json", meta)
        _curves(run, cfg)
        summary = {
            "kind": cfg.kind,
            "steps": fitted.steps,
            "val_rrg": val,
            "val_perplexity": ppl,
            "val_code_usage": used,
            "samples": fitted.samples,
            "seconds": fitted.seconds,
            "samples_per_s": fitted.samples / max(fitted.seconds, 1e-9),
            "world_size": dist.world,
        }
    for s in stores:
        s.close()
    return summary


def _curves(run, cfg: TrainLamConfig) -> None:
    from wbvla_cli.plotting import _plt

    ms = run.read_metrics()
    tr = [m for m in ms if "mse" in m]
    va = [m for m in ms if "val_rrg" in m]
    if not tr:
        return
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    st = [m["step"] for m in tr]
    ax[0].plot(st, [m["mse"] for m in tr], label="reconstruction MSE")
    ax[0].plot(st, [m["base_mse"] for m in tr], label="copy-last-frame MSE", alpha=0.7)
    ax[0].set_yscale("log")
    ax[0].set_xlabel("step")
    ax[0].legend(fontsize=8)
    ax[1].plot(st, [m["rrg_batch"] for m in tr], label="train batch", alpha=0.6)
    if va:
        ax[1].plot([m["step"] for m in va], [m["val_rrg"] for m in va], "o-", label="val")
    ax[1].set_ylabel("RRG")
    ax[1].set_xlabel("step")
    ax[1].legend(fontsize=8)
    ax[2].plot(st, [m["perplexity"] for m in tr], label="perplexity")
    ax[2].plot(st, [m["code_usage"] * cfg.codebook_size for m in tr], label="codes used", alpha=0.7)
    ax[2].set_xlabel("step")
    ax[2].legend(fontsize=8)
    fig.suptitle(f"train-lam --kind {cfg.kind} ({cfg.backbone})")
    fig.tight_layout()
    with run.artifact("curves.png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def load_lam(run_dir: str | Path, kind: str | tuple[str, ...] | None = None, device: str = "cpu"):
    """(backbone, model, meta) of a complete train-lam run; a run of another kind is a one-line error."""
    from safetensors.torch import load_file

    from wbvla_cli.runs import open_parent

    info = open_parent(run_dir, "train-lam", kind)
    meta = json.loads(info.artifact("lam.json").read_text())
    if meta.get("format") != FORMAT:
        raise ConfigError(f"{info.path}/lam.json is not a wbvla LAM")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ConfigError(
            f"{info.path}/lam.json is format version {meta.get('format_version')}; "
            f"this wbvla reads version {FORMAT_VERSION}"
        )
    backbone = make_backbone(
        meta["backbone"], meta["image_size"], meta["patch"], meta.get("backbone_path")
    ).to(device)
    model = LatentActionModel(LamArch(**meta["arch"])).to(device)
    model.load_state_dict(load_file(str(info.artifact("lam.safetensors")), device=device))
    model.eval()
    return backbone, model, meta, info
