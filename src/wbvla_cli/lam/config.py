"""`train-lam` configuration."""

from __future__ import annotations

from dataclasses import dataclass

from wbvla_cli.errors import ConfigError
from wbvla_cli.training.schedule import LoopConfig, loop_from

KINDS = ("loco", "mani", "shared")


@dataclass(frozen=True)
class TrainLamConfig:
    kind: str = "loco"
    data: tuple[str, ...] = ()
    backbone: str = "patch"  # patch | dinov2
    backbone_path: str | None = None
    image_size: int = 128  # must match the stores' frames
    patch: int = 16
    width: int = 192
    depth: int = 3
    decoder_depth: int = 3
    heads: int = 4
    latent_tokens: int = 4  # UniVLA uses 4
    codebook_size: int = 16
    code_dim: int = 32
    k_min_s: float = 0.5
    k_max_s: float = 1.0
    batch_size: int = 32  # global, across DDP processes
    lr: float = 4e-4
    weight_decay: float = 0.01
    warmup_steps: int = 100
    steps: int = 2000
    minutes: float = 0.0  # stop after this wall-clock budget (0: none)
    codebook_weight: float = 1.0
    commitment_weight: float = 0.25
    restart_every: int = 25  # dead-code restart period (steps); 0 disables
    log_every: int = 10
    val_every: int = 200
    checkpoint_every: int = 200
    amp: str = "auto"  # auto (bf16 on CUDA), bf16, off
    threads: int = 0  # torch intra-op threads (0: torch's default)
    seed: int = 0
    device: str = "cpu"

    def loop(self) -> LoopConfig:
        """The harness's view of this config (schedule, budget, cadence)."""
        return loop_from(self)

    def validate(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"--kind must be loco, mani or shared (got {self.kind!r})")
        if not self.data:
            raise ConfigError("give at least one --data STORE")
        if self.backbone not in ("patch", "dinov2"):
            raise ConfigError(f"--backbone must be patch or dinov2 (got {self.backbone!r})")
        if self.width % self.heads:
            raise ConfigError("--width must be a multiple of --heads")
        for name in (
            "width",
            "depth",
            "decoder_depth",
            "heads",
            "latent_tokens",
            "codebook_size",
            "code_dim",
            "steps",
            "patch",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name.replace('_', '-')} must be at least 1")
        if self.codebook_size < 2:
            raise ConfigError("--codebook-size must be at least 2")
        if not 0 < self.k_min_s <= self.k_max_s:
            raise ConfigError("need 0 < k-min <= k-max (seconds)")
        if self.batch_size < 2:
            raise ConfigError("--batch-size must be at least 2")
        if self.kind == "shared" and self.batch_size % 2:
            raise ConfigError("--kind shared balances every batch: --batch-size must be even")
        if self.amp not in ("auto", "bf16", "off"):
            raise ConfigError("--amp must be auto, bf16 or off")
        if self.lr <= 0:
            raise ConfigError("--lr must be positive")
