"""``pretrain-vla`` configuration."""

from __future__ import annotations

from dataclasses import dataclass

from wbvla_cli.errors import ConfigError
from wbvla_cli.training.schedule import LoopConfig, loop_from


def parse_store_values(items: tuple[str, ...], what: str) -> dict[str, float]:
    """('STORE=0.25', ...) -> {STORE: 0.25}; a bad item is a one-line error naming the option."""
    out: dict[str, float] = {}
    for item in items:
        store, sep, value = str(item).rpartition("=")
        try:
            v = float(value)
        except ValueError:
            v = float("nan")
        if not sep or not store or v != v:
            raise ConfigError(f"--{what} takes STORE=NUMBER (got {item!r})")
        out[store] = v
    return out


STEMS = ("patch", "conv")


def check_stem(kind: str, patch: int) -> None:
    """A one-line ConfigError for a stem this module cannot build."""
    if kind not in STEMS:
        raise ConfigError(f"--stem must be one of {', '.join(STEMS)} (got {kind!r})")
    if kind == "conv" and (patch < 2 or patch & (patch - 1)):
        raise ConfigError(f"--stem conv halves the image per layer: --patch must be a power of two >= 2 "
                          f"(got {patch})")  # fmt: skip


@dataclass(frozen=True)
class PretrainVlaConfig:
    lam_loco: str | None = None  # train-lam run of kind loco
    lam_mani: str | None = None  # train-lam run of kind mani
    lam_shared: str | None = None  # one shared LAM labels both heads (the paper's ablation)
    data: tuple[str, ...] = ()
    weights: tuple[str, ...] = ()  # STORE=W: sampling weight per store (default: balanced, 1 each)
    fractions: tuple[str, ...] = ()  # STORE=F: share of the store's training clips used (data scaling)
    stride: int = 2  # frames between labelled pairs within a clip
    backbone: str = "scratch"  # scratch: a small ViT + instruction tokens + latent queries | hf: a local VLM
    backbone_path: str | None = None  # --backbone hf: a local Hugging Face VLM directory (never downloaded)
    patch: int = 16
    stem: str = "patch"  # patch: a ViT patch embedding | conv: a convolutional stem (vla/model.py)
    width: int = 192
    depth: int = 4
    heads: int = 4
    max_text: int = 16  # instruction tokens (longer ones are cut)
    vocab_size: int = 512
    # joint: all latent positions at once | autoregressive: each sees the previous codes | auto: joint for the
    # scratch backbone (docs/vla.md has the measurement), autoregressive for hf (a causal LM continues its prompt)
    decoding: str = "auto"
    language_only: bool = True  # train the image-blanked baseline beside the model
    batch_size: int = 64
    lr: float = 5e-4
    weight_decay: float = 0.05
    warmup_steps: int = 100
    steps: int = 2000
    minutes: float = 0.0
    log_every: int = 10
    val_every: int = 200
    checkpoint_every: int = 200
    val_limit: int = 1024  # held-out samples evaluated
    amp: str = "auto"
    threads: int = 0
    seed: int = 0
    device: str = "cpu"

    def lam_runs(self) -> dict[str, str]:
        """Head -> LAM run: c_mani and c_loco, c_mani alone (mani-only), or one shared code (``shared``)."""
        if self.lam_shared:
            return {"shared": self.lam_shared}
        return {h: run for h, run in (("mani", self.lam_mani), ("loco", self.lam_loco)) if run}

    def heads_wanted(self) -> tuple[str, ...]:
        return tuple(self.lam_runs())

    def decoding_used(self) -> str:
        if self.decoding != "auto":
            return self.decoding
        return "autoregressive" if self.backbone == "hf" else "joint"

    def loop(self) -> LoopConfig:
        """The harness's view of this config (schedule, budget, cadence)."""
        return loop_from(self)

    def validate(self) -> None:
        if self.lam_shared and (self.lam_loco or self.lam_mani):
            raise ConfigError(
                "--lam-shared labels both heads: give it alone, not with --lam-loco or --lam-mani"
            )
        if not self.lam_shared and not self.lam_mani:
            raise ConfigError("give --lam-mani RUN (and --lam-loco RUN), or --lam-shared RUN")
        if not self.data:
            raise ConfigError("give at least one --data STORE")
        if self.backbone not in ("scratch", "hf"):
            raise ConfigError(f"--backbone must be scratch or hf (got {self.backbone!r})")
        if self.backbone == "hf" and not self.backbone_path:
            raise ConfigError("--backbone hf needs --backbone-path DIR (a local Hugging Face VLM directory)")
        if self.backbone == "scratch" and self.backbone_path:
            raise ConfigError("--backbone-path is read by --backbone hf only")
        if self.decoding not in ("auto", "joint", "autoregressive"):
            raise ConfigError(f"--decoding must be auto, joint or autoregressive (got {self.decoding!r})")
        if self.backbone == "hf" and self.decoding == "joint":
            raise ConfigError(
                "--backbone hf decodes autoregressively (the codes continue the prompt as tokens)"
            )
        for name in ("width", "depth", "heads", "steps", "patch", "stride", "max_text", "batch_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} must be at least 1")
        if self.width % self.heads:
            raise ConfigError("--width must be a multiple of --heads")
        if self.backbone == "hf" and self.stem != "patch":
            raise ConfigError("--stem shapes the scratch backbone; --backbone hf brings its own vision tower")
        check_stem(self.stem, self.patch)
        if self.vocab_size < 8:
            raise ConfigError("--vocab-size must be at least 8")
        if self.lr <= 0:
            raise ConfigError("--lr must be positive")
        if self.amp not in ("auto", "bf16", "off"):
            raise ConfigError("--amp must be auto, bf16 or off")
        for w in parse_store_values(self.weights, "weight").values():
            if w < 0:
                raise ConfigError("--weight values must be >= 0")
        for f in parse_store_values(self.fractions, "fraction").values():
            if not 0.0 <= f <= 1.0:
                raise ConfigError("--fraction values must lie in [0, 1]")
