"""Pretraining the VLA on latent labels with the shared harness, and what it learned on held-out pairs.

Run directory (``runs/pretrain-vla/<stamp>-<name>/``)::

    labels.h5             the latent labels of every sample (cached; reused on --resume)
    tokenizer.json        the instruction tokenizer (scratch backbone)
    hf/                   --backbone hf: the trained VLM and its processor (save_pretrained, code tokens added)
    vla.json              format wbvla-vla v1: architecture, heads (LAM run, codebook, positions), image size,
                          instruction format, tokenizer file
    vla.safetensors       the VLA (scratch backbone); language_only.safetensors: the image-blanked baseline
    eval.json, eval.md    held-out top-1 / top-3 per head beside the majority and language-only baselines
    curves.png            training loss and held-out top-1 of both models
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from wbvla_cli.data.store import ClipStore
from wbvla_cli.training.distributed import DistContext
from wbvla_cli.training.loop import StepOutput, adamw, autocast, fit
from wbvla_cli.vla.config import PretrainVlaConfig
from wbvla_cli.vla.data import Sampler
from wbvla_cli.vla.labels import LabelSet
from wbvla_cli.vla.model import LatentVLA, VlaArch, ce_loss
from wbvla_cli.vla.tokenizer import InstructionTokenizer

FORMAT = "wbvla-vla"
FORMAT_VERSION = 1
INSTRUCTION_FORMAT = "the task instruction as given, lower-cased, word-level tokens"


class Pair(nn.Module):
    """The VLA and its language-only twin (built by the same ``make``), trained side by side on the same batches."""

    def __init__(self, make: Callable[[], nn.Module], language_only: bool):
        super().__init__()
        self.vla: Any = make()  # LatentVLA or HfVLA: forward(images, text, codes) and predict(images, text)
        self.language_only: Any = make() if language_only else None

    def forward(self, images, text, codes):
        out = {"vla": self.vla(images, text, codes)}
        if self.language_only is not None:
            out["language_only"] = self.language_only(images, text, codes, blank_image=True)
        return out


class Batches:
    """Images, instruction ids and codes of sample indices; ``encode`` turns the instructions into ids once."""

    def __init__(self, labels: LabelSet, stores: list[ClipStore], encode: Callable[[list[str]], np.ndarray]):
        self.labels, self.stores = labels, stores
        self.text = encode(labels.instructions)  # (U, L)

    def __call__(
        self, idx: np.ndarray, device: str
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        L = self.labels
        frames = np.stack([self.stores[int(L.store[i])].frame(int(L.clip[i]), int(L.t[i])) for i in idx])
        text = self.text[L.instruction[idx]]
        codes = {h: torch.from_numpy(c[idx].astype(np.int64)).to(device) for h, c in L.codes.items()}
        return torch.from_numpy(frames).to(device), torch.from_numpy(text).to(device), codes


class VlaTask:
    def __init__(self, cfg: PretrainVlaConfig, model: Pair, sampler: Sampler, batches: Batches,
                 val_idx: np.ndarray, majority: dict[str, np.ndarray], dist: DistContext):  # fmt: skip
        self.cfg, self._model, self.sampler, self.batches = cfg, model, sampler, batches
        self.val_idx, self.majority, self.dist = val_idx, majority, dist

    @property
    def model(self) -> nn.Module:
        return self._model

    def step(self, step: int, module: nn.Module) -> StepOutput:
        idx = self.sampler.batch(step, self.cfg.batch_size, self.dist.rank, self.dist.world)
        images, text, codes = self.batches(idx, self.dist.device)
        with autocast(self.cfg.amp, self.dist.device):
            out = module(images, text, codes)
        losses = {k: ce_loss(v, codes) for k, v in out.items()}
        return StepOutput(sum(losses.values()), self.cfg.batch_size, losses)  # type: ignore[arg-type]

    def after_step(self, step: int, out: StepOutput) -> dict[str, float]:
        return {}

    def metrics(self, step: int, out: StepOutput) -> dict[str, float]:
        return {f"loss_{k}": float(v.detach()) for k, v in out.aux.items()}

    def validate(self, step: int) -> dict[str, float]:
        ev = evaluate(self._model, self.batches, self.val_idx, self.majority, self.dist.device)
        return {f"val_top1_{h}{'' if m == 'vla' else '_lang'}": r["top1"] for m, heads in ev.items()
                if m in ("vla", "language_only") for h, r in heads.items()}  # fmt: skip


def topk(logits: torch.Tensor, codes: torch.Tensor, k: int) -> float:
    """Share of code positions whose true code is among the k most likely (mean over samples and positions)."""
    top = logits.topk(min(k, logits.shape[-1]), -1).indices  # (B, T, k)
    return float((top == codes.long().unsqueeze(-1)).any(-1).float().mean())


@torch.no_grad()
def evaluate(model: Pair, batches: Batches, idx: np.ndarray, majority: dict[str, np.ndarray], device: str,
             batch: int = 128) -> dict[str, dict[str, dict[str, float]]]:  # fmt: skip
    """{vla | language_only | majority: {head: {top1, top3}}} on the samples ``idx``."""
    model.eval()
    sums: dict[str, dict[str, list[float]]] = {}
    n = 0
    for i in range(0, len(idx), batch):
        chunk = idx[i : i + batch]
        images, text, codes = batches(chunk, device)
        outs = {"vla": model.vla.predict(images, text)}
        if model.language_only is not None:
            outs["language_only"] = model.language_only.predict(images, text, blank_image=True)
        for m, logits in outs.items():
            for h, lg in logits.items():
                s = sums.setdefault(m, {}).setdefault(h, [0.0, 0.0])
                s[0] += topk(lg, codes[h], 1) * len(chunk)
                s[1] += topk(lg, codes[h], 3) * len(chunk)
        for h, maj in majority.items():
            hit = (codes[h].cpu().numpy() == maj[None]).mean()
            s = sums.setdefault("majority", {}).setdefault(h, [0.0, 0.0])
            s[0] += float(hit) * len(chunk)
            s[1] = float("nan")  # one code per position: top-3 is not defined for it
        n += len(chunk)
    model.train()
    return {m: {h: {"top1": v[0] / max(n, 1), "top3": v[1] / max(n, 1)} for h, v in heads.items()}
            for m, heads in sums.items()}  # fmt: skip


def majority_codes(labels: LabelSet, train_idx: np.ndarray) -> dict[str, np.ndarray]:
    """Per head and position, the most frequent code among the training samples."""
    out = {}
    for h, c in labels.codes.items():
        k = labels.codebook[h]
        sel = c[train_idx].astype(np.int64)
        out[h] = np.array([np.bincount(sel[:, j], minlength=k).argmax() for j in range(sel.shape[1])])
    return out


def train(run, run_path: Path, cfg: PretrainVlaConfig, ui, resumed: bool, prep: dict[str, Any],
          dist: DistContext | None = None) -> dict[str, Any]:  # fmt: skip
    """Train on the prepared labels; ``run`` is the Run on rank 0 and None elsewhere."""
    dist = dist or DistContext(device=cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    labels: LabelSet = prep["labels"]
    stores = [ClipStore(p) for p in prep["store_paths"]]
    sampler = Sampler(labels, [[c.clip_id for c in s.clips] for s in stores], prep["weights"], prep["fractions"],
                      cfg.seed)  # fmt: skip
    val_all = np.flatnonzero(labels.val)
    val_idx = val_all[np.linspace(0, len(val_all) - 1, min(cfg.val_limit, len(val_all))).astype(int)]
    train_idx = np.concatenate(sampler.pools)
    majority = majority_codes(labels, train_idx)
    head_tokens = tuple((h, labels.codes[h].shape[1], labels.codebook[h]) for h in cfg.heads_wanted())
    torch.manual_seed(cfg.seed)  # the same initial weights on every rank
    arch: VlaArch | None = None
    if cfg.backbone == "hf":
        from wbvla_cli.vla.hf import HfVLA

        model = Pair(lambda: HfVLA(cfg.backbone_path, head_tokens, stores[0].height), cfg.language_only)  # type: ignore[arg-type]
        encode: Callable[[list[str]], np.ndarray] = model.vla.prompter  # type: ignore[assignment]
    else:
        tok_path = run_path / "tokenizer.json"
        tokenizer = (InstructionTokenizer.load(tok_path, cfg.max_text) if tok_path.is_file()
                     else InstructionTokenizer.train(labels.instructions, cfg.vocab_size, cfg.max_text))  # fmt: skip
        if dist.is_main and not tok_path.is_file():
            with run.artifact("tokenizer.json") as tmp:
                tokenizer.save(tmp)
        arch = VlaArch(image_size=stores[0].height, patch=cfg.patch, stem=cfg.stem, width=cfg.width, depth=cfg.depth,
                       heads=cfg.heads, vocab=tokenizer.vocab_size, max_text=cfg.max_text, pad_id=tokenizer.pad_id,
                       head_tokens=head_tokens, decoding=cfg.decoding_used())  # fmt: skip
        model = Pair(lambda: LatentVLA(arch), cfg.language_only)  # type: ignore[arg-type]
        encode = tokenizer
    model = model.to(dist.device)
    loop = cfg.loop()
    opt = adamw(model, loop, no_decay=lambda n, p: "pos" in n or "query" in n or "embed" in n or "text" in n)
    batches = Batches(labels, stores, encode)
    task = VlaTask(cfg, model, sampler, batches, val_idx, majority, dist)
    fitted = fit(task, opt, loop, run=run, run_path=run_path, resumed=resumed, dist=dist,
                 progress=ui.progress, description="pretrain-vla")  # fmt: skip
    summary: dict[str, Any] = {}
    if dist.is_main:
        ev = evaluate(model, batches, val_idx, majority, dist.device)
        heads = {h: {"top1": ev["vla"][h]["top1"], "top3": ev["vla"][h]["top3"],
                     "majority": ev["majority"][h]["top1"],
                     "language_only": ev.get("language_only", {}).get(h, {}).get("top1")}
                 for h in cfg.heads_wanted()}  # fmt: skip
        write_artifacts(
            run,
            cfg,
            model,
            arch,
            head_tokens,
            stores[0].height,
            prep,
            heads,
            ev,
            fitted.steps,
            len(val_idx),
            sampler,
        )
        summary = {"steps": fitted.steps, "heads": heads, "samples": fitted.samples, "seconds": fitted.seconds,
                   "parameters": sum(p.numel() for p in model.vla.parameters()), "world_size": dist.world,
                   "train_samples": int(len(train_idx)), "val_samples": int(len(val_idx))}  # fmt: skip
    for s in stores:
        s.close()
    return summary


def write_artifacts(run, cfg, model: Pair, arch: VlaArch | None, head_tokens, image_size: int, prep, heads, ev,
                    steps: int, n_val: int, sampler: Sampler) -> None:  # fmt: skip
    from wbvla_cli.runs import save_tensors

    meta: dict[str, Any] = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "backbone": cfg.backbone,
        "decoding": cfg.decoding_used(), "image_layout": "HWC uint8 RGB (head camera)",
        "heads": {h: {"lam": prep["lam_runs"][h], "positions": t, "codebook": k} for h, t, k in head_tokens},
        "steps": steps,
    }  # fmt: skip
    if arch is None:  # --backbone hf
        from wbvla_cli.vla.hf import PROMPT, code_token

        with run.artifact_dir("hf") as tmp:
            model.vla.save(tmp)  # type: ignore[operator]
        meta.update({"image_size": int(image_size), "hf_dir": "hf", "family": model.vla.kind,
                     "backbone_path": str(cfg.backbone_path), "head_tokens": [list(h) for h in head_tokens],
                     "instruction_format": "prompt: " + PROMPT, "code_tokens": code_token("HEAD", 0).replace("0", "k")})  # fmt: skip
    else:
        with run.artifact("vla.safetensors") as tmp:
            save_tensors(tmp, dict(model.vla.state_dict()))
        meta.update({"arch": arch.to_json(), "image_size": arch.image_size, "instruction_format": INSTRUCTION_FORMAT,
                     "tokenizer": "tokenizer.json"})  # fmt: skip
    if model.language_only is not None:
        with run.artifact("language_only.safetensors") as tmp:
            save_tensors(tmp, dict(model.language_only.state_dict()))
    run.write_json("vla.json", meta)
    run.write_json("eval.json", {"steps": steps, "val_samples": n_val, "heads": heads, "detail": ev,
                                 "train_samples_per_store": sampler.sizes()})  # fmt: skip
    with run.artifact("eval.md") as tmp:
        tmp.write_text(table(heads, steps, n_val))
    _curves(run)


def table(heads: dict[str, dict[str, Any]], steps: int, n_val: int) -> str:
    rows = [f"# pretrain-vla: held-out latent-action accuracy ({n_val} pairs, {steps} steps)", "",
            "| head | top-1 | top-3 | majority top-1 | language-only top-1 |", "| --- | --- | --- | --- | --- |"]  # fmt: skip
    for h, r in heads.items():
        lang = "-" if r["language_only"] is None else f"{100 * r['language_only']:.1f} %"
        rows.append(
            f"| c_{h} | {100 * r['top1']:.1f} % | {100 * r['top3']:.1f} % | {100 * r['majority']:.1f} % | {lang} |"
        )
    return "\n".join(rows) + "\n"


def _curves(run) -> None:
    from wbvla_cli.plotting import loss_and_val_curves

    ms = run.read_metrics()
    train = sorted({k for m in ms if "loss_vla" in m for k in m if k.startswith("loss_")})
    val = sorted({k for m in ms for k in m if k.startswith("val_top1_")})

    def name(k: str) -> str:
        short = k[5:] if k.startswith("loss_") else k[9:]
        return short.replace("_lang", " (language only)").replace("_", " ")

    loss_and_val_curves(
        run, "pretrain-vla", train, val, ("cross-entropy (sum over heads)", "held-out top-1"), name
    )


def load_vla(
    run_dir: str | Path, device: str = "cpu"
) -> tuple[nn.Module, Callable[[list[str]], np.ndarray], dict]:
    """(model, instruction encoder, meta) of a complete pretrain-vla run, without its training state.

    The model answers ``predict(images, encode(instructions))`` with logits per head, whichever the backbone."""
    from safetensors.torch import load_file

    from wbvla_cli.errors import ConfigError
    from wbvla_cli.runs import open_parent

    info = open_parent(run_dir, "pretrain-vla")
    meta = json.loads(info.artifact("vla.json").read_text())
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise ConfigError(f"{info.path}/vla.json is not a wbvla VLA of format version {FORMAT_VERSION}")
    if meta.get("backbone") == "hf":
        from wbvla_cli.vla.hf import HfVLA

        for o in info.manifest.get("outputs", []):  # every file of hf/ against the manifest's sha256
            if o["path"].startswith(meta["hf_dir"] + "/"):
                info.artifact(o["path"])
        hf = HfVLA(info.path / meta["hf_dir"], tuple(tuple(h) for h in meta["head_tokens"]),  # type: ignore[misc]
                   int(meta["image_size"]), add_tokens=False).to(device)  # fmt: skip
        hf.eval()
        return hf, hf.prompter, meta
    arch = VlaArch.from_json(meta["arch"])
    model = LatentVLA(arch).to(device)
    model.load_state_dict(load_file(str(info.artifact("vla.safetensors")), device=device))
    model.eval()
    return model, InstructionTokenizer.load(info.artifact("tokenizer.json"), arch.max_text), meta
