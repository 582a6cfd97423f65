"""``finetune`` configuration."""

from __future__ import annotations

from dataclasses import dataclass

from wbvla_cli.errors import ConfigError
from wbvla_cli.training.schedule import LoopConfig, loop_from
from wbvla_cli.vla.config import check_stem


@dataclass(frozen=True)
class FinetuneConfig:
    vla: str = ""  # a pretrain-vla run, or "none": the same architecture from scratch (the w/o-LAM ablation)
    data: tuple[str, ...] = ()  # demonstration stores (collect-ego --synthetic teleop, or teleoperated)
    lora_rank: int = 8  # 0: full finetuning of the VLA (always so with --vla none)
    lora_alpha: float = 16.0
    lora_targets: tuple[str, ...] = ("linear1", "linear2")  # trunk MLPs (torch's attention is fused)
    export: str = "merged"  # merged: LoRA folded into the weights | adapter: base VLA + LoRA weights
    use_state: bool = True  # the decoder reads the robot state s_t (--no-state: the ablation)
    gripper_state: bool = False  # s_t also holds the measured gripper joints (off: the decoder copies them)
    time_state: bool = False  # s_t also holds the seconds since the instruction (the robot's clock)
    time_log: float = 0.0  # s_t also holds log(1 + t / this): the first seconds resolved (0: off)
    height_state: bool = True  # s_t holds the measured pelvis height (off: h* cannot copy it, data.py)
    command_state: bool = False  # s_t also holds the locomotion flags executed so far, summed per axis
    height_classes: bool = False  # h* also classified over the demonstrations' stance levels, executed as one
    height_weight: float = 1.0  # weight of the h* level cross-entropy (--height-classes)
    chunk: int = 10  # actions predicted per tick (10 Hz; 1 s), executed with temporal ensembling (docs/vla.md: measured)
    ensemble: float = 0.5  # ACT: weights exp(-m i) over the predictions for one tick, i = 0 the oldest
    decoder_width: int = 128
    flag_weight: float = 1.0  # weight of the locomotion-flag cross-entropy beside the L1 regression
    flag_balance: float = 0.0  # flag classes weighted by frequency^-p over the training demos (0: unweighted)
    grip_weight: float = 1.0  # weight of the gripper open/closed cross-entropy
    latent_weight: float = 0.0  # weight of the latent-action cross-entropy kept from pretraining (0: off)
    scene_weight: float = 0.0  # weight of the auxiliary scene-pose L1 (the stores' scene_pose; 0: off)
    keyframe_weight: float = 0.0  # the steps where the demo departs from what the robot does weigh 1 + this
    scene_input: bool = False  # the decoder reads the scene head's own (detached) estimate beside s_t
    scene_views: int = 0  # labelled views per task, off the demos' paths, for the scene head (views.py)
    views_seed: int = 300  # their layouts' seed (the held-out views: seed + 1); not the demos' nor eval's
    shift: int = 0  # training images shifted by up to this many pixels (finetune/augment.py; 0: off)
    color: float = 0.0  # training images' brightness and contrast jittered by up to this factor (0: off)
    grip_lead: int = (
        0  # label each gripper closing this many 10 Hz steps early (the command leads the contact)
    )
    # the VLA's architecture when --vla none (otherwise the pretrained run's)
    width: int = 192
    depth: int = 4
    heads: int = 4
    patch: int = 16
    stem: str = "patch"  # patch: a ViT patch embedding | conv: a convolutional stem (vla/model.py)
    max_text: int = 16
    vocab_size: int = 512
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 0.01
    warmup_steps: int = 100
    steps: int = 2000
    minutes: float = 0.0
    log_every: int = 10
    val_every: int = 200
    checkpoint_every: int = 200
    val_limit: int = 512
    amp: str = "auto"
    threads: int = 0
    seed: int = 0
    device: str = "cpu"

    @property
    def from_scratch(self) -> bool:
        return self.vla == "none"

    def loop(self) -> LoopConfig:
        return loop_from(self)

    def validate(self) -> None:
        if not self.vla:
            raise ConfigError("give --vla RUN (a pretrain-vla run) or --vla none (no latent pretraining)")
        if not self.data:
            raise ConfigError("give at least one --data STORE of task demonstrations")
        if self.export not in ("merged", "adapter"):
            raise ConfigError(f"--export must be merged or adapter (got {self.export!r})")
        if self.export == "adapter" and (self.from_scratch or self.lora_rank == 0):
            raise ConfigError("--export adapter needs LoRA on a pretrained VLA (--vla RUN, --lora-rank > 0)")
        for name in ("chunk", "steps", "batch_size", "decoder_width", "width", "depth", "heads", "patch"):
            if getattr(self, name) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} must be at least 1")
        if self.from_scratch:
            check_stem(self.stem, self.patch)
        elif self.stem != "patch":
            raise ConfigError(
                "--stem shapes the VLA of --vla none; a pretrained VLA keeps its own (pretrain-vla --stem)"
            )
        if self.lora_rank < 0:
            raise ConfigError("--lora-rank must be >= 0 (0: full finetuning)")
        if not 0 <= self.grip_lead <= 10:
            raise ConfigError(f"--grip-lead must lie in [0, 10] steps (got {self.grip_lead})")
        if self.time_state and not self.use_state:
            raise ConfigError("--time-state adds to s_t: it needs the state (drop --no-state)")
        if self.command_state and not self.use_state:
            raise ConfigError("--command-state adds to s_t: it needs the state (drop --no-state)")
        if self.time_log < 0 or (self.time_log > 0 and not self.time_state):
            raise ConfigError(f"--time-log must be > 0 seconds with --time-state, or 0 (got {self.time_log})")
        if self.shift < 0:
            raise ConfigError(f"--shift must be >= 0 pixels (got {self.shift})")
        if not 0 <= self.color < 1:
            raise ConfigError(f"--color must lie in [0, 1) (got {self.color})")
        if not 0 <= self.flag_balance <= 1:
            raise ConfigError(f"--flag-balance must lie in [0, 1] (got {self.flag_balance})")
        if self.height_weight < 0:
            raise ConfigError("--height-weight must be >= 0")
        if self.latent_weight < 0:
            raise ConfigError("--latent-weight must be >= 0")
        if self.scene_weight < 0:
            raise ConfigError(f"--scene-weight must be >= 0 (got {self.scene_weight})")
        if self.keyframe_weight < 0:
            raise ConfigError(f"--keyframe-weight must be >= 0 (got {self.keyframe_weight})")
        if self.scene_views < 0:
            raise ConfigError(f"--scene-views must be >= 0 (got {self.scene_views})")
        if self.scene_views > 0 and self.scene_weight <= 0:
            raise ConfigError("--scene-views trains the scene head: it needs --scene-weight > 0")
        if self.scene_input and self.scene_weight <= 0:
            raise ConfigError("--scene-input reads the scene head's estimate: it needs --scene-weight > 0")
        if self.latent_weight > 0 and self.from_scratch:
            raise ConfigError(
                "--latent-weight needs a pretrained VLA (--vla RUN): --vla none has no latent actions"
            )
        if self.ensemble < 0:
            raise ConfigError("--ensemble must be >= 0")
        if self.lr <= 0:
            raise ConfigError("--lr must be positive")
        if self.amp not in ("auto", "bf16", "off"):
            raise ConfigError("--amp must be auto, bf16 or off")
