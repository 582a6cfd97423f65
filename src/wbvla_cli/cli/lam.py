"""`wbvla train-lam` (VQ-VAE latent action models, torchrun-ready) and `wbvla rrg` (their RRG table)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from wbvla_cli.cli import common as c


def train_lam(
    kind: Annotated[str | None, typer.Option("--kind", help="loco, mani or shared.")] = None,
    data: Annotated[
        list[Path] | None, typer.Option("--data", help="Clip stores (or collect-ego runs).")
    ] = None,
    backbone: Annotated[str | None, typer.Option("--backbone", help="patch (default) or dinov2.")] = None,
    backbone_path: Annotated[
        Path | None, typer.Option("--backbone-path", help="Local DINOv2 directory (Hugging Face format).")
    ] = None,
    steps: Annotated[int | None, typer.Option("--steps", help="Optimiser steps.")] = None,
    minutes: Annotated[float | None, typer.Option("--minutes", help="Stop after this many minutes.")] = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", help="Global batch (all processes).")
    ] = None,
    lr: Annotated[float | None, typer.Option("--lr", help="Peak learning rate.")] = None,
    latent_tokens: Annotated[
        int | None, typer.Option("--latent-tokens", help="Latent tokens per action.")
    ] = None,
    codebook_size: Annotated[int | None, typer.Option("--codebook-size", help="Codebook entries.")] = None,
    code_dim: Annotated[int | None, typer.Option("--code-dim", help="Codebook entry size.")] = None,
    width: Annotated[int | None, typer.Option("--width", help="Transformer width.")] = None,
    depth: Annotated[int | None, typer.Option("--depth", help="Encoder blocks.")] = None,
    heads: Annotated[int | None, typer.Option("--heads", help="Attention heads.")] = None,
    decoder_depth: Annotated[int | None, typer.Option("--decoder-depth", help="Decoder blocks.")] = None,
    image_size: Annotated[
        int | None, typer.Option("--image-size", help="Frame side (must match the stores).")
    ] = None,
    patch: Annotated[int | None, typer.Option("--patch", help="Patch side (patch backbone).")] = None,
    k_min: Annotated[float | None, typer.Option("--k-min", help="Shortest frame gap (s).")] = None,
    k_max: Annotated[float | None, typer.Option("--k-max", help="Longest frame gap (s).")] = None,
    codebook_weight: Annotated[
        float | None, typer.Option("--codebook-weight", help="Weight of ||sg[z]-c||^2.")
    ] = None,
    commitment_weight: Annotated[
        float | None, typer.Option("--commitment-weight", help="Weight of ||z-sg[c]||^2 (beta).")
    ] = None,
    amp: Annotated[str | None, typer.Option("--amp", help="auto (bf16 on CUDA), bf16 or off.")] = None,
    threads: Annotated[int | None, typer.Option("--threads", help="torch threads per process.")] = None,
    checkpoint_every: Annotated[
        int | None, typer.Option("--checkpoint-every", help="Steps between checkpoints.")
    ] = None,
    val_every: Annotated[int | None, typer.Option("--val-every", help="Steps between validations.")] = None,
    runs_root: c.RunsRoot = Path("runs"),
    name: c.Name = None,
    resume: c.Resume = None,
    seed: c.Seed = None,
    device: c.Device = None,
    config: c.ConfigFile = None,
    quiet: c.Quiet = False,
    json: c.Json = False,
) -> None:
    import torch.distributed as dist

    from wbvla_cli.lam.config import TrainLamConfig
    from wbvla_cli.lam.train import init_distributed, open_stores, train

    dev = c.resolve_device(device or "cpu")
    rank, world = init_distributed(dev)
    common = c.Common(
        runs_root=runs_root, name=name, resume=resume, config=config, quiet=quiet or rank != 0, json=json
    )
    overrides = {
        "kind": kind,
        "data": tuple(str(d) for d in data) if data else None,
        "backbone": backbone,
        "backbone_path": str(backbone_path) if backbone_path else None,
        "steps": steps,
        "minutes": minutes,
        "batch_size": batch_size,
        "lr": lr,
        "latent_tokens": latent_tokens,
        "codebook_size": codebook_size,
        "code_dim": code_dim,
        "width": width,
        "depth": depth,
        "heads": heads,
        "decoder_depth": decoder_depth,
        "image_size": image_size,
        "patch": patch,
        "k_min_s": k_min,
        "k_max_s": k_max,
        "codebook_weight": codebook_weight,
        "commitment_weight": commitment_weight,
        "amp": amp,
        "threads": threads,
        "checkpoint_every": checkpoint_every,
        "val_every": val_every,
        "seed": seed,
        "device": dev if device else None,
    }

    def check(cfg: TrainLamConfig) -> None:
        from wbvla_cli.lam.backbones import make_backbone
        from wbvla_cli.lam.data import PairBatches

        stores = open_stores(cfg)
        PairBatches(stores, cfg.kind, (cfg.k_min_s, cfg.k_max_s), "train", cfg.seed)
        make_backbone(cfg.backbone, cfg.image_size, cfg.patch, cfg.backbone_path)
        for s in stores:
            s.close()

    payload: list = [None]
    err: list = [None]
    run = None
    if rank == 0:
        try:
            run, cfg, resumed = c.start_run(
                "train-lam",
                TrainLamConfig,
                common,
                overrides,
                default_name=kind or "lam",
                kind=None,
                check=check,
            )
            run.manifest["kind"] = cfg.kind
            payload = [(str(run.path), cfg, resumed)]
        except Exception as e:
            err = [e]
            payload = [None]
    if world > 1:
        dist.broadcast_object_list(payload, 0)
    if payload[0] is None:
        if err[0] is not None:
            raise err[0]
        raise SystemExit(2)  # rank 0 reported the error
    run_path, cfg, resumed = payload[0]
    ui = c.UI(common)
    summary = train(run, Path(run_path), cfg, ui, resumed, rank, world, dev)
    if world > 1:
        dist.barrier()
    if rank == 0:
        run.finish(summary)
        if json:
            c.emit_json({"run_dir": str(run.path), **summary})
        else:
            ui.info(
                f"[green]done[/green] {run.path}: val RRG {summary['val_rrg']:.3f}, perplexity {summary['val_perplexity']:.1f}"
            )
    if world > 1:
        dist.destroy_process_group()


def rrg(
    lam: Annotated[
        list[str] | None, typer.Option("--lam", help="A train-lam run, or NAME=RUN (repeat).")
    ] = None,
    data: Annotated[list[Path] | None, typer.Option("--data", help="Clip stores to evaluate on.")] = None,
    split: Annotated[str | None, typer.Option("--split", help="val (default), train or all.")] = None,
    k: Annotated[float | None, typer.Option("--k", help="Frame gap (s); default the LAM's mean gap.")] = None,
    pairs_per_clip: Annotated[
        int | None, typer.Option("--pairs-per-clip", help="Evaluation pairs per clip.")
    ] = None,
    runs_root: c.RunsRoot = Path("runs"),
    name: c.Name = None,
    device: c.Device = None,
    config: c.ConfigFile = None,
    quiet: c.Quiet = False,
    json: c.Json = False,
) -> None:
    from wbvla_cli.lam.rrg import RrgConfig, check, run_rrg

    common = c.Common(runs_root=runs_root, name=name, config=config, quiet=quiet, json=json)
    overrides = {
        "lams": tuple(lam) if lam else None,
        "data": tuple(str(d) for d in data) if data else None,
        "split": split,
        "k_s": k,
        "pairs_per_clip": pairs_per_clip,
        "device": c.resolve_device(device) if device else None,
    }
    run, cfg, _ = c.start_run("rrg", RrgConfig, common, overrides, default_name="rrg", check=check)
    ui = c.UI(common)
    result = run_rrg(run, cfg, ui)
    run.finish({"lams": result["lams"]})
    if json:
        c.emit_json({"run_dir": str(run.path), "lams": result["lams"]})
    else:
        ui.console.print(result["table"])
        ui.info(f"[green]done[/green] {run.path}")
