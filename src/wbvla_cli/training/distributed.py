"""The process group of a ``torchrun`` launch, right on CPUs (gloo) and GPUs (NCCL).

Under NCCL every collective tensor must live on this process's own GPU, and each process must own one GPU
(``torch.cuda.set_device(LOCAL_RANK)``), or all ranks pile onto ``cuda:0``. :class:`DistContext` keeps that
in one place: stages call its collectives with tensors on any device and get them back where they were.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

from wbvla_cli.errors import ConfigError


def dist_env() -> tuple[int, int, int]:
    """(rank, world size, local rank) from torchrun's environment; (0, 1, 0) without it."""
    return (
        int(os.environ.get("RANK", 0)),
        int(os.environ.get("WORLD_SIZE", 1)),
        int(os.environ.get("LOCAL_RANK", 0)),
    )


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: str = "cpu"  # this process's compute device: "cpu" or "cuda:<local_rank>"

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1

    @property
    def comm_device(self) -> torch.device:
        """Where collective tensors must live: this process's GPU under NCCL, the CPU under gloo."""
        return torch.device(self.device if self.device.startswith("cuda") else "cpu")

    # ----------------------------------------------------------- collectives
    def all_reduce_sum(self, x: torch.Tensor) -> torch.Tensor:
        if not self.active:
            return x
        t = x.detach().to(self.comm_device).clone()
        dist.all_reduce(t)
        return t.to(x.device)

    def all_gather_cat(self, x: torch.Tensor) -> torch.Tensor:
        """Concatenate every rank's ``x`` (same shape on each rank) along dim 0, rank order."""
        if not self.active:
            return x
        t = x.detach().to(self.comm_device).contiguous()
        parts = [torch.empty_like(t) for _ in range(self.world)]
        dist.all_gather(parts, t)
        return torch.cat(parts).to(x.device)

    def any(self, flag: bool) -> bool:
        """True on every rank when ``flag`` is true on any rank."""
        if not self.active:
            return flag
        t = torch.tensor([1.0 if flag else 0.0], device=self.comm_device)
        dist.all_reduce(t)
        return bool(t.item() > 0)

    def value_from_main(self, x: float) -> float:
        """Rank 0's ``x`` on every rank: one wall clock for every rank's schedule, and a budget that stops all
        ranks at the same step."""
        if not self.active:
            return x
        t = torch.tensor([x], dtype=torch.float64, device=self.comm_device)
        dist.broadcast(t, 0)
        return float(t.item())

    def broadcast_objects(self, objects: list[Any]) -> None:
        if self.active:
            dist.broadcast_object_list(objects, 0)

    def barrier(self) -> None:
        if self.active:
            if self.comm_device.type == "cuda":
                dist.barrier(device_ids=[self.local_rank])
            else:
                dist.barrier()

    def wrap(self, model: torch.nn.Module) -> torch.nn.Module:
        """DistributedDataParallel over ``model`` (already on ``device``), or ``model`` alone."""
        if not self.active:
            return model
        if self.comm_device.type == "cuda":
            return torch.nn.parallel.DistributedDataParallel(
                model, device_ids=[self.local_rank], output_device=self.local_rank
            )
        return torch.nn.parallel.DistributedDataParallel(model)

    def close(self) -> None:
        if self.active and dist.is_initialized():
            dist.destroy_process_group()


def init_distributed(device: str) -> DistContext:
    """Join torchrun's process group (when launched by it) on ``device`` ("cpu" or "cuda")."""
    rank, world, local = dist_env()
    dev = "cpu"
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError("--device cuda: no CUDA device is available")
        if local >= torch.cuda.device_count():
            raise ConfigError(
                f"LOCAL_RANK {local} has no GPU: {torch.cuda.device_count()} visible, launch one process per GPU"
            )
        torch.cuda.set_device(local)
        dev = f"cuda:{local}"
    ctx = DistContext(rank=rank, world=world, local_rank=local, device=dev)
    if world > 1 and not dist.is_initialized():
        if dev.startswith("cuda"):
            dist.init_process_group("nccl", device_id=torch.device(dev))
        else:
            dist.init_process_group("gloo")
    return ctx
