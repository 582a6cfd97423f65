"""What the LAM sees of a frame: pixel patches (trained from scratch) or frozen DINOv2 patch features.

Both map uint8 frames (B, H, W, 3) to tokens (B, N, P); the decoder's target is the later frame's
tokens, so RRG is measured in pixel space for ``patch`` and in DINOv2 feature space for ``dinov2``
(as UniVLA does).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from wbvla_cli.errors import ConfigError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


PIXEL_MEAN, PIXEL_STD = 0.5, 0.25


class PatchBackbone(nn.Module):
    """Non-overlapping p x p pixel patches, standardised ((x - 0.5) / 0.25 for x in [0, 1]); no parameters.

    The scale matters for training, not for RRG (a ratio): on raw [0, 1] pixels the reconstruction error
    of a 1 s gap is about 0.02, too small against the VQ terms, which then collapse the codebook.
    """

    kind = "patch"

    def __init__(self, image_size: int, patch: int):
        super().__init__()
        if image_size % patch:
            raise ConfigError(f"image size {image_size} is not a multiple of the patch size {patch}")
        self.patch = patch
        self.grid = image_size // patch
        self.num_tokens = self.grid * self.grid
        self.token_dim = 3 * patch * patch

    @torch.no_grad()
    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = frames.float().div_(255.0).sub_(PIXEL_MEAN).div_(PIXEL_STD)  # (B, H, W, 3)
        b, h, w, c = x.shape
        p = self.patch
        x = x.reshape(b, h // p, p, w // p, p, c).permute(0, 1, 3, 2, 4, 5)
        return x.reshape(b, (h // p) * (w // p), p * p * c)

    def unpatch(self, tokens: torch.Tensor) -> torch.Tensor:
        """Tokens (B, N, P) back to images (B, H, W, 3) in [0, 1]."""
        b = tokens.shape[0]
        g, p = self.grid, self.patch
        x = tokens.reshape(b, g, g, p, p, 3).permute(0, 1, 3, 2, 4, 5)
        return x.reshape(b, g * p, g * p, 3) * PIXEL_STD + PIXEL_MEAN


class Dinov2Backbone(nn.Module):
    mean: torch.Tensor  # buffers
    std: torch.Tensor

    """A frozen DINOv2 from a local directory, never downloaded. Two layouts are read:

    * Hugging Face format (``config.json`` with ``model_type`` dinov2 or dinov2_with_registers, and
      weights), through ``transformers`` with ``local_files_only=True``;
    * a torch hub checkout of facebookresearch/dinov2 (``hubconf.py``): the entry point (``dinov2_vits14``
      unless the directory holds ``<entry>*.pth`` weights naming another) is built with
      ``pretrained=False`` and the ``.pth`` weights in the directory are loaded into it.
    """

    kind = "dinov2"

    def __init__(self, path: str | Path, image_size: int):
        super().__init__()
        path = Path(path)
        if not path.is_dir():
            raise ConfigError(f"--backbone-path {path}: not a directory")
        if (path / "hubconf.py").is_file() and not (path / "config.json").is_file():
            self._load_hub(path)
        else:
            self._load_hf(path)
        self.model.eval().requires_grad_(False)
        self.side = max(self.patch, (image_size // self.patch) * self.patch)
        self.grid = self.side // self.patch
        self.num_tokens = self.grid * self.grid
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def _load_hf(self, path: Path) -> None:
        cfg_file = path / "config.json"
        if not cfg_file.is_file():
            raise ConfigError(
                f"--backbone-path {path} is not a DINOv2 model directory (no config.json or hubconf.py)"
            )
        try:
            model_type = json.loads(cfg_file.read_text()).get("model_type")
        except (OSError, json.JSONDecodeError) as e:
            raise ConfigError(f"--backbone-path {path}: config.json cannot be read: {e}") from None
        if model_type not in ("dinov2", "dinov2_with_registers"):
            raise ConfigError(f"--backbone-path {path} holds a '{model_type}' model, not a DINOv2")
        try:
            from transformers import AutoModel
        except ImportError:
            raise ConfigError("--backbone dinov2 needs transformers: pip install 'wbvla[dinov2]'") from None
        try:
            self.model = AutoModel.from_pretrained(str(path), local_files_only=True)
        except Exception as e:  # transformers raises OSError/ValueError with long messages
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ConfigError(f"--backbone-path {path}: the DINOv2 weights do not load: {first}") from None
        cfg = self.model.config
        self.patch = int(cfg.patch_size)
        self.token_dim = int(cfg.hidden_size)
        self.skip = 1 + int(getattr(cfg, "num_register_tokens", 0) or 0)
        self.hub = False

    def _load_hub(self, path: Path) -> None:
        weights = sorted(path.glob("*.pth")) + sorted((path / "checkpoints").glob("*.pth"))
        if not weights:
            raise ConfigError(
                f"--backbone-path {path}: a torch hub checkout needs its .pth weights in the directory"
            )
        entry = "dinov2_vits14"
        for cand in ("dinov2_vitg14", "dinov2_vitl14", "dinov2_vitb14", "dinov2_vits14"):
            if weights[0].name.startswith(cand):
                entry = cand + ("_reg" if "_reg" in weights[0].name else "")
        try:
            self.model = torch.hub.load(str(path), entry, source="local", pretrained=False)
            state = torch.load(weights[0], map_location="cpu", weights_only=True)
            self.model.load_state_dict(state)
        except Exception as e:  # hubconf errors, missing entry points, key mismatches
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ConfigError(
                f"--backbone-path {path}: not a loadable DINOv2 hub checkout ({entry}): {first}"
            ) from None
        if not hasattr(self.model, "forward_features"):
            raise ConfigError(f"--backbone-path {path}: {entry} is not a DINOv2 (no forward_features)")
        ps = self.model.patch_size
        self.patch = int(ps[0] if isinstance(ps, (tuple, list)) else ps)
        self.token_dim = int(self.model.embed_dim)
        self.skip = 0
        self.hub = True

    @torch.no_grad()
    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = frames.float().div(255.0).permute(0, 3, 1, 2)
        if x.shape[-1] != self.side or x.shape[-2] != self.side:
            x = F.interpolate(
                x, size=(self.side, self.side), mode="bilinear", align_corners=False, antialias=True
            )
        x = (x - self.mean) / self.std
        if self.hub:
            return self.model.forward_features(x)["x_norm_patchtokens"]
        out = self.model(pixel_values=x).last_hidden_state
        return out[:, self.skip :]


def make_backbone(kind: str, image_size: int, patch: int, path: str | None) -> PatchBackbone | Dinov2Backbone:
    if kind == "patch":
        return PatchBackbone(image_size, patch)
    if kind == "dinov2":
        if not path:
            raise ConfigError(
                "--backbone dinov2 needs --backbone-path DIR (a local Hugging Face DINOv2 directory)"
            )
        return Dinov2Backbone(path, image_size)
    raise ConfigError(f"unknown backbone {kind!r}: patch or dinov2")
