"""The optimisation loop of the learned stages (train-lam now; pretrain-vla and finetune next).

A stage supplies a :class:`TrainTask` (the model, one step's loss, what to log and validate) and a
:class:`LoopConfig`; :func:`fit` does the rest the same way for all of them: AdamW with linear warmup and
cosine decay (Loshchilov and Hutter), bf16 autocast on CUDA, gradient clipping, a NaN stop agreed by every
rank that names the last good checkpoint, safetensors checkpoints with the optimiser state, ``--resume``
from the newest one, a wall-clock budget that stops every rank at the same step and ends the cosine decay
when it ends, and a progress bar.

Checkpoint layout (``checkpoints/ckpt-<step>.safetensors``): ``model.<name>`` for the task's model state,
``opt.<param index>.<name>`` for the optimiser state; the param groups go into ``ckpt-<step>.json``.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from wbvla_cli.errors import WbvlaError
from wbvla_cli.training.distributed import DistContext
from wbvla_cli.training.schedule import LoopConfig, decay_position, lr_at

__all__ = ["LoopConfig", "lr_at", "fit", "NanLoss", "StepOutput", "TrainTask", "adamw", "autocast"]


class NanLoss(WbvlaError):
    exit_code = 3


def amp_enabled(amp: str, device: str) -> bool:
    return amp == "bf16" or (amp == "auto" and device.startswith("cuda"))


def autocast(amp: str, device: str) -> contextlib.AbstractContextManager:
    """bf16 autocast where ``amp`` asks for it (a no-op context otherwise)."""
    return torch.autocast(
        device_type="cuda" if device.startswith("cuda") else "cpu",
        dtype=torch.bfloat16,
        enabled=amp_enabled(amp, device),
    )


def adamw(
    model: torch.nn.Module,
    loop: LoopConfig,
    no_decay: Callable[[str, torch.nn.Parameter], bool] | None = None,
) -> torch.optim.AdamW:
    """AdamW with weight decay on matrices only (and not on what ``no_decay`` names: codebooks, embeddings)."""

    def skip(n: str, p: torch.nn.Parameter) -> bool:
        return p.ndim < 2 or (no_decay is not None and no_decay(n, p))

    params = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    decay = [p for n, p in params if not skip(n, p)]
    rest = [p for n, p in params if skip(n, p)]
    return torch.optim.AdamW(
        [{"params": decay, "weight_decay": loop.weight_decay}, {"params": rest, "weight_decay": 0.0}],
        lr=loop.lr,
        betas=loop.betas,
    )


def optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The optimiser state as flat tensors (safetensors) and its JSON-ready param groups."""
    sd = opt.state_dict()
    tensors = {}
    for i, st in sd["state"].items():
        for name, v in st.items():
            tensors[f"opt.{i}.{name}"] = v if isinstance(v, torch.Tensor) else torch.tensor(v)
    return tensors, {"param_groups": sd["param_groups"]}


def load_optimizer(opt: torch.optim.Optimizer, tensors: dict[str, np.ndarray], groups: list) -> None:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, v in tensors.items():
        if not key.startswith("opt."):
            continue
        _, i, name = key.split(".", 2)
        state.setdefault(int(i), {})[name] = torch.from_numpy(np.array(v))
    opt.load_state_dict({"state": state, "param_groups": groups})


@dataclass
class StepOutput:
    """One step's forward pass: the loss to minimise, the samples it covered (all ranks) and whatever the
    task wants back in ``after_step`` and ``metrics``."""

    loss: torch.Tensor
    samples: int
    aux: Any = None


class TrainTask(Protocol):
    """What a stage gives :func:`fit`."""

    @property
    def model(self) -> torch.nn.Module:
        """The model trained: checkpointed as model.*; wrapped in DDP under torchrun."""
        ...

    def step(self, step: int, module: torch.nn.Module) -> StepOutput:
        """Forward pass and loss of step ``step`` (``module`` is the model, or its DDP wrapper)."""
        ...

    def after_step(self, step: int, out: StepOutput) -> dict[str, float]:
        """After the optimiser step, on every rank (collectives allowed); values join this step's log."""
        ...

    def metrics(self, step: int, out: StepOutput) -> dict[str, float]:
        """Scalars to log (rank 0, every ``log_every`` steps)."""
        ...

    def validate(self, step: int) -> dict[str, float]:
        """Held-out scalars (rank 0, every ``val_every`` steps); empty when there is nothing to validate."""
        ...


@dataclass
class FitResult:
    start: int  # the step training (re)started from
    steps: int  # steps done in all, including those before a resume
    samples: int  # samples seen by this process's loop (all ranks' share)
    seconds: float


def _noop(n: int = 1) -> None:
    return None


def resume_from(run_path: Path, model: torch.nn.Module, opt: torch.optim.Optimizer) -> int | None:
    """Load the newest checkpoint of ``run_path`` into model and optimiser; its step, or None without one."""
    from wbvla_cli.runs import latest_checkpoint

    ck = latest_checkpoint(run_path)
    if ck is None:
        return None
    state = {
        k[len("model.") :]: torch.from_numpy(np.array(v))
        for k, v in ck.tensors.items()
        if k.startswith("model.")
    }
    model.load_state_dict(state)
    load_optimizer(opt, ck.tensors, ck.state["param_groups"])
    return int(ck.step)


def save_checkpoint(run, step: int, model: torch.nn.Module, opt: torch.optim.Optimizer) -> None:
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    ot, groups = optimizer_tensors(opt)
    run.save_checkpoint(step, {**tensors, **ot}, groups)


def fit(
    task: TrainTask,
    opt: torch.optim.Optimizer,
    loop: LoopConfig,
    *,
    run,
    run_path: Path,
    resumed: bool,
    dist: DistContext,
    progress: Callable[[str, int], contextlib.AbstractContextManager] | None = None,
    description: str = "train",
) -> FitResult:
    """Train ``task.model`` for ``loop.steps`` steps (from the newest checkpoint when ``resumed``).

    ``run`` is the Run on rank 0 and None elsewhere; ``run_path`` is known to every rank (each reads the
    same checkpoint on resume).
    """
    start = 0
    last_good: int | None = None
    if resumed:
        got = resume_from(run_path, task.model, opt)
        if got is not None:
            start = last_good = got
        if run is not None:
            run.truncate_metrics(start)  # lines past the checkpoint belong to work the resume redoes
    # the decay's position at the start of this leg: a run resumed past warmup under a budget goes on from the
    # rate its checkpoint was written at (which the budget may have decayed further than its steps had)
    u0 = 0.0
    if start >= loop.warmup_steps and loop.minutes > 0:
        u0 = decay_position(float(opt.param_groups[0]["lr"]), loop)
    budget_s = loop.minutes * 60
    elapsed = 0.0  # rank 0's clock, the same on every rank
    module = dist.wrap(task.model)
    board = _Board(run_path / "tensorboard") if dist.is_main and run is not None else None
    t0 = time.perf_counter()
    samples = 0
    cm = progress(description, loop.steps) if (progress is not None and dist.is_main) else None
    with cm if cm is not None else contextlib.nullcontext(_noop) as advance:
        advance(start)
        done = start
        for step in range(start, loop.steps):
            spent = u0 + (1 - u0) * min(1.0, elapsed / budget_s) if budget_s > 0 else 0.0
            for g in opt.param_groups:
                g["lr"] = lr_at(step, loop, spent)
            out = task.step(step, module)
            if dist.any(not bool(torch.isfinite(out.loss.detach()).all())):
                where = (
                    f"the last good checkpoint is step {last_good}"
                    if last_good is not None
                    else "no checkpoint was written yet"
                )
                raise NanLoss(
                    f"the loss became NaN or infinite at step {step}: training stopped; {where} "
                    "(continue from it with --resume)"
                )
            opt.zero_grad(set_to_none=True)
            out.loss.backward()
            if loop.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(task.model.parameters(), loop.grad_clip)
            opt.step()
            extra = task.after_step(step, out)
            samples += out.samples
            done = step + 1
            if dist.is_main:
                advance(1)
                if done % loop.log_every == 0 or done == loop.steps:
                    dt = time.perf_counter() - t0
                    logged = {**task.metrics(step, out), **extra, "lr": opt.param_groups[0]["lr"],
                              "samples_per_s": samples / max(dt, 1e-9)}  # fmt: skip
                    run.log_metrics(done, **logged)
                    if board is not None:
                        board.scalars(done, "train", logged)
                if done % loop.val_every == 0 or done == loop.steps:
                    val = task.validate(done)
                    if val:
                        run.log_metrics(done, **val)
                        if board is not None:
                            board.scalars(done, "val", val)
            if done % loop.checkpoint_every == 0 or done == loop.steps:
                if dist.is_main:
                    save_checkpoint(run, done, task.model, opt)
                last_good = done
            if budget_s > 0:
                elapsed = dist.value_from_main(time.perf_counter() - t0)
                if elapsed > budget_s:
                    if dist.is_main:
                        save_checkpoint(run, done, task.model, opt)
                    break
    if board is not None:
        board.close()
    return FitResult(start=start, steps=done, samples=samples, seconds=time.perf_counter() - t0)


class _Board:
    """TensorBoard scalars beside metrics.jsonl (``tensorboard --logdir RUN/tensorboard``)."""

    def __init__(self, path: Path):
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(path))

    def scalars(self, step: int, group: str, values: dict[str, Any]) -> None:
        for k, v in values.items():
            if isinstance(v, (int, float)) and math.isfinite(float(v)):
                self.writer.add_scalar(f"{group}/{k}", float(v), step)

    def close(self) -> None:
        self.writer.close()
