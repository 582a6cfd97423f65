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

import contextlib
import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from wbvla_cli.data.store import ClipStore
from wbvla_cli.errors import ConfigError, WbvlaError
from wbvla_cli.lam.backbones import make_backbone
from wbvla_cli.lam.config import TrainLamConfig
from wbvla_cli.lam.data import PairBatches, eval_pairs
from wbvla_cli.lam.model import LamArch, LatentActionModel, code_stats, vq_loss

FORMAT = "wbvla-lam"
FORMAT_VERSION = 1


class NanLoss(WbvlaError):
    exit_code = 3


def dist_env() -> tuple[int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def init_distributed(device: str) -> tuple[int, int]:
    rank, world = dist_env()
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    return rank, world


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


def lr_at(step: int, cfg: TrainLamConfig) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    u = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(u, 1.0))))


def _opt_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = opt.state_dict()
    tensors = {}
    for i, st in sd["state"].items():
        for name, v in st.items():
            tensors[f"opt.{i}.{name}"] = v if isinstance(v, torch.Tensor) else torch.tensor(v)
    return tensors, {"param_groups": sd["param_groups"]}


def _load_opt(opt: torch.optim.Optimizer, tensors: dict[str, np.ndarray], groups: list) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, v in tensors.items():
        if not key.startswith("opt."):
            continue
        _, i, name = key.split(".", 2)
        state.setdefault(int(i), {})[name] = torch.from_numpy(np.array(v))
    opt.load_state_dict({"state": state, "param_groups": groups})


def _gather(x: torch.Tensor, world: int) -> torch.Tensor:
    if world == 1:
        return x
    parts = [torch.empty_like(x) for _ in range(world)]
    dist.all_gather(parts, x.contiguous())
    return torch.cat(parts)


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
    out = []
    for si, s in enumerate(stores):
        domain = None if cfg.kind == "shared" else cfg.kind
        ids = s.select(split="val", domain=domain)
        out.extend((si, c, t, kk) for c, t, kk in eval_pairs(s, ids, k, per_clip=4))
    rng = np.random.default_rng(0)
    if len(out) > limit:
        out = [out[i] for i in sorted(rng.choice(len(out), limit, replace=False))]
    return out


def train(
    run,
    run_path: Path,
    cfg: TrainLamConfig,
    ui,
    resumed: bool,
    rank: int = 0,
    world: int = 1,
    device: str = "cpu",
) -> dict[str, Any]:
    """Train; ``run`` is the Run on rank 0 and None elsewhere (``run_path`` is known to every rank)."""
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    if cfg.batch_size % world:
        raise ConfigError(f"--batch-size {cfg.batch_size} must be divisible by the {world} DDP processes")
    stores = open_stores(cfg)
    batches = PairBatches(stores, cfg.kind, (cfg.k_min_s, cfg.k_max_s), "train", cfg.seed)
    vpairs = val_pairs(cfg, stores)
    backbone, model = build_model(cfg, device)
    decay = [p for n, p in model.named_parameters() if p.ndim >= 2 and "codebook" not in n]
    no_decay = [p for n, p in model.named_parameters() if p.ndim < 2 or "codebook" in n]
    opt = torch.optim.AdamW(
        [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
        lr=cfg.lr,
        betas=(0.9, 0.95),
    )
    start = 0
    last_good = None
    if resumed:
        from wbvla_cli.runs import latest_checkpoint

        ck = latest_checkpoint(run_path)  # every rank reads the same checkpoint
        if ck is not None:
            state = {
                k[len("model.") :]: torch.from_numpy(np.array(v))
                for k, v in ck.tensors.items()
                if k.startswith("model.")
            }
            model.load_state_dict(state)
            _load_opt(opt, ck.tensors, ck.state["param_groups"])
            start = int(ck.step)
            last_good = start
        if run is not None:
            run.truncate_metrics(start)  # lines past the checkpoint belong to work the resume redoes
    ddp = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    use_amp = cfg.amp == "bf16" or (cfg.amp == "auto" and device == "cuda")
    t0 = time.perf_counter()
    samples = 0
    hist_val: list[tuple[int, float]] = []
    summary: dict[str, Any] = {}
    progress_cm = (
        ui.progress(f"train-lam {cfg.kind}", cfg.steps) if rank == 0 else contextlib.nullcontext(_noop)
    )
    with progress_cm as advance:
        advance(start)
        step = start
        for step in range(start, cfg.steps):
            for g in opt.param_groups:
                g["lr"] = lr_at(step, cfg)
            pairs = batches.batch(step, cfg.batch_size, rank, world)
            x_t = backbone(pairs.o_t.to(device))
            x_tk = backbone(pairs.o_tk.to(device))
            with torch.autocast(
                device_type="cuda" if device == "cuda" else "cpu", dtype=torch.bfloat16, enabled=use_amp
            ):
                out = ddp(x_t, x_tk)
            out = {k: (v.float() if v.is_floating_point() else v) for k, v in out.items()}
            losses = loss_fn(out, x_tk, cfg.codebook_weight, cfg.commitment_weight)
            bad = torch.tensor([0.0 if torch.isfinite(losses["loss"]) else 1.0])
            if world > 1:
                dist.all_reduce(bad)
            if bad.item() > 0:
                where = (
                    f"the last good checkpoint is step {last_good}"
                    if last_good is not None
                    else "no checkpoint was written yet"
                )
                raise NanLoss(
                    f"the loss became NaN or infinite at step {step}: training stopped; {where} "
                    f"(continue from it with --resume)"
                )
            opt.zero_grad(set_to_none=True)
            losses["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            counts = torch.bincount(out["codes"].reshape(-1), minlength=cfg.codebook_size).float()
            if world > 1:
                dist.all_reduce(counts)
            model.vq.usage += counts.to(model.vq.usage.device)
            samples += cfg.batch_size
            restarted = 0
            if cfg.restart_every and (step + 1) % cfg.restart_every == 0:
                restarted = restart_dead_codes(model, _gather(out["z"].detach(), world), cfg.seed, step)
            done = step + 1
            if rank == 0:
                advance(1)
            if rank == 0 and (done % cfg.log_every == 0 or done == cfg.steps):
                with torch.no_grad():
                    base = float(((x_t - x_tk) ** 2).mean())
                mse = float(losses["mse"].detach())
                ppl, used = code_stats(out["codes"], cfg.codebook_size)
                dt = time.perf_counter() - t0
                run.log_metrics(
                    done,
                    loss=float(losses["loss"].detach()),
                    mse=mse,
                    base_mse=base,
                    rrg_batch=(base - mse) / base if base > 0 else 0.0,
                    codebook=float(losses["codebook"].detach()),
                    commit=float(losses["commit"].detach()),
                    perplexity=ppl,
                    code_usage=used,
                    restarted=restarted,
                    lr=opt.param_groups[0]["lr"],
                    samples_per_s=samples / max(dt, 1e-9),
                )
            if rank == 0 and vpairs and (done % cfg.val_every == 0 or done == cfg.steps):
                ev = evaluate(backbone, model, stores, vpairs, device)
                v = rrg(ev["base"], ev["recon"])
                hist_val.append((done, v))
                run.log_metrics(done, val_rrg=v)
            if done % cfg.checkpoint_every == 0 or done == cfg.steps:
                if rank == 0:
                    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
                    ot, ost = _opt_tensors(opt)
                    run.save_checkpoint(done, {**tensors, **ot}, ost)
                last_good = done
            stop = torch.tensor(
                [1.0 if cfg.minutes > 0 and time.perf_counter() - t0 > cfg.minutes * 60 else 0.0]
            )
            if world > 1:
                dist.broadcast(stop, 0)
            if stop.item() > 0:
                if rank == 0:
                    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
                    ot, ost = _opt_tensors(opt)
                    run.save_checkpoint(done, {**tensors, **ot}, ost)
                break
        steps_done = step + 1 if cfg.steps > start else start
    if rank == 0:
        ev = evaluate(backbone, model, stores, vpairs, device) if vpairs else None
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
            "steps": steps_done,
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
        elapsed = time.perf_counter() - t0
        summary = {
            "kind": cfg.kind,
            "steps": steps_done,
            "val_rrg": val,
            "val_perplexity": ppl,
            "val_code_usage": used,
            "samples": samples,
            "seconds": elapsed,
            "samples_per_s": samples / max(elapsed, 1e-9),
            "world_size": world,
        }
    for s in stores:
        s.close()
    return summary


def loss_fn(out, target, cbw, cw):
    """The VQ-VAE loss (a module-level name, so that tests can inject a failure)."""
    return vq_loss(out, target, cbw, cw)


def _noop(n: int = 1) -> None:
    return None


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
    backbone = make_backbone(
        meta["backbone"], meta["image_size"], meta["patch"], meta.get("backbone_path")
    ).to(device)
    model = LatentActionModel(LamArch(**meta["arch"])).to(device)
    model.load_state_dict(load_file(str(info.artifact("lam.safetensors")), device=device))
    model.eval()
    return backbone, model, meta, info
