"""Training of an LMO controller with rsl-rl-lib's ``OnPolicyRunner`` (PPO), stage by stage.

Layout of a ``train-lmo`` run directory::

    stage1/ tensorboard/ (rsl-rl scalars), checkpoint.pt (latest, for --resume), model.pt (final),
            policy.onnx, policy.pt, policy.json
    stage2/ ...              (initialised from stage1/model.pt, or from --init RUN)
    policy.onnx, policy.pt, policy.json   (the last stage's export)
    curves.png, metrics.jsonl, summary.json

A stage is done when its ``model.pt`` exists; ``--resume`` skips done stages and continues the current one
from ``checkpoint.pt`` (weights, optimiser, iteration; the simulation restarts from fresh episodes).
"""

from __future__ import annotations

import contextlib
import io
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wbvla_cli.errors import RunError
from wbvla_cli.fsutil import atomic_path, write_json
from wbvla_cli.lmo.config import PPOConfig, TrainLmoConfig
from wbvla_cli.runs import Run, RunInfo


def runner_config(ppo: PPOConfig, symmetry: bool) -> dict[str, Any]:
    """rsl-rl 5.x train_cfg dict (a fresh dict every call: rsl-rl pops keys out of it)."""
    alg: dict[str, Any] = {
        "class_name": "PPO",
        "learning_rate": ppo.learning_rate,
        "num_learning_epochs": ppo.num_learning_epochs,
        "num_mini_batches": ppo.num_mini_batches,
        "clip_param": ppo.clip_param,
        "entropy_coef": ppo.entropy_coef,
        "gamma": ppo.gamma,
        "lam": ppo.lam,
        "desired_kl": ppo.desired_kl,
        "max_grad_norm": ppo.max_grad_norm,
        "schedule": "adaptive",
        "value_loss_coef": 1.0,
        "use_clipped_value_loss": True,
    }
    if symmetry:
        from wbvla_cli.lmo.symmetry import augment

        alg["symmetry_cfg"] = {
            "data_augmentation_func": augment,
            "use_data_augmentation": True,
            "use_mirror_loss": False,
        }
    model = {"class_name": "MLPModel", "hidden_dims": list(ppo.hidden_dims), "activation": ppo.activation,
             "obs_normalization": ppo.obs_normalization}  # fmt: skip
    return {
        "num_steps_per_env": ppo.num_steps_per_env,
        "save_interval": 10**9,
        "obs_groups": {"actor": ["policy"], "critic": ["policy", "privileged"]},
        "algorithm": alg,
        "actor": {
            **model,
            "distribution_cfg": {
                "class_name": "GaussianDistribution",
                "init_std": ppo.init_std,
                "std_type": "scalar",
            },
        },
        "critic": dict(model),
        "logger": "tensorboard",
        "check_for_nan": True,
    }


def make_runner(env, ppo: PPOConfig, log_dir: Path, on_iteration, device: str, dist=None):
    """rsl-rl's OnPolicyRunner over ``env``; with ``dist`` (a torchrun DistContext of several processes) its
    multi-GPU path: parameters broadcast from rank 0, gradients and KL averaged over the ranks. rsl-rl joins a
    NCCL group on CUDA itself; here the group is the one the stage harness joined (gloo on CPUs, NCCL on GPUs),
    so the same training runs on several CPU processes or machines as on several GPUs."""
    from rsl_rl.runners import OnPolicyRunner
    from rsl_rl.utils.logger import Logger

    world = dist.world if dist is not None else 1
    rank = dist.rank if dist is not None else 0

    class _Logger(Logger):
        def log(self, it, *args, **kwargs):  # type: ignore[override]
            collect, learn = kwargs.get("collect_time", 0.0), kwargs.get("learn_time", 0.0)
            extras = list(self.ep_extras)
            with contextlib.redirect_stdout(io.StringIO()):
                super().log(it, *args, **kwargs)
            on_iteration(it, extras, kwargs.get("loss_dict", {}), collect, learn, self)

    class _Runner(OnPolicyRunner):
        checkpoint_path: Path | None = None

        def _configure_multi_gpu(self) -> None:  # the harness's process group, whatever the device
            self.gpu_world_size, self.is_distributed = world, world > 1
            self.gpu_global_rank = rank
            self.gpu_local_rank = dist.local_rank if dist is not None else 0
            self.cfg["multi_gpu"] = (
                {"global_rank": rank, "local_rank": self.gpu_local_rank, "world_size": world}
                if world > 1
                else None
            )

        def save(
            self, path: str, infos: dict | None = None
        ) -> None:  # rsl-rl's own saves go to our checkpoint
            if self.checkpoint_path is None:
                return
            save_runner(self, self.checkpoint_path, self.current_learning_iteration + 1)

    use_sym = ppo.symmetry and env.mirror is not None
    cfg = runner_config(ppo, use_sym)
    with contextlib.redirect_stdout(io.StringIO()):
        runner = _Runner(env, cfg, log_dir=str(log_dir), device=device)
    old = runner.logger
    runner.logger = _Logger(log_dir=old.log_dir, cfg=old.cfg, env_cfg=old.env_cfg, num_envs=old.num_envs,
                            is_distributed=world > 1, gpu_world_size=world, gpu_global_rank=rank,
                            device=old.device)  # fmt: skip
    runner.logger.git_status_repos = []
    return runner, use_sym


def save_runner(runner, path: Path, iterations_done: int) -> None:
    d = runner.alg.save()
    d["iter"] = int(iterations_done)
    # plain ints and floats only, so that loading needs no pickle (torch.load(weights_only=True))
    curriculum = {k: float(v) for k, v in runner.env.curriculum_state().items()}
    d["infos"] = {"iterations_done": int(iterations_done), "curriculum": curriculum}
    with atomic_path(path) as tmp:
        torch.save(d, tmp)


def load_weights(runner, path: Path, full: bool) -> int:
    """Load a checkpoint: everything including the curriculum (resume) or the actor and critic alone (init).
    An init whose observation lacks blocks this env appends (``env.extra_dim``: after the history, and after
    the privileged terms) is widened by zero weights for them (:func:`widen_inputs`). Returns its iteration."""
    try:
        d = torch.load(path, weights_only=True, map_location="cpu")  # tensors and plain containers only
    except Exception as e:
        raise RunError(f"checkpoint {path} cannot be read: {str(e).splitlines()[0]}") from None
    load_cfg = None if full else {"actor": True, "critic": True}
    extra = int(getattr(runner.env, "extra_dim", 0))
    if not full and extra:
        d = widen_inputs(d, runner, extra)
    try:
        runner.alg.load(d, load_cfg, strict=True)
    except RuntimeError as e:
        raise RunError(f"checkpoint {path} does not fit this policy (different observation or network size): "
                       f"{str(e).splitlines()[0]}") from None  # fmt: skip
    if full:
        runner.env.load_curriculum_state((d.get("infos") or {}).get("curriculum", {}))
    return int(d.get("iter", 0))


def widen_inputs(d: dict, runner, extra: int) -> dict:
    """A checkpoint trained without the env's ``extra`` appended inputs, made to fit: the actor's input is
    [history | extra], the critic's [history | extra | privileged | extra]; the new inputs get zero weights in
    the first layer (the policy starts as it was) and a unit normaliser. A checkpoint that already fits, or
    that differs otherwise, is returned as is (and the strict load says why it does not fit)."""
    actor_in = runner.alg.actor.state_dict()["mlp.0.weight"].shape[1]
    critic_in = runner.alg.critic.state_dict()["mlp.0.weight"].shape[1]
    a_old = d["actor_state_dict"]["mlp.0.weight"].shape[1]
    c_old = d["critic_state_dict"]["mlp.0.weight"].shape[1]
    if (a_old, c_old) != (actor_in - extra, critic_in - 2 * extra):
        return d
    hist, priv = a_old, c_old - a_old
    maps = {
        "actor_state_dict": torch.arange(a_old),
        "critic_state_dict": torch.cat([torch.arange(hist), hist + extra + torch.arange(priv)]),
    }
    sizes = {"actor_state_dict": actor_in, "critic_state_dict": critic_in}
    out = dict(d)
    for key, cols in maps.items():
        sd = dict(d[key])
        for name, fill in (("mlp.0.weight", 0.0), ("obs_normalizer._mean", 0.0),
                           ("obs_normalizer._var", 1.0), ("obs_normalizer._std", 1.0)):  # fmt: skip
            if name not in sd:
                continue
            t = sd[name]
            wide = torch.full((t.shape[0], sizes[key]), fill, dtype=t.dtype)
            wide[:, cols] = t
            sd[name] = wide
        out[key] = sd
    return out


def check_init(info: RunInfo, cfg: TrainLmoConfig) -> Path:
    """The model of a complete train-lmo run usable as ``--init`` for this config."""
    rc = info.config
    if rc.get("robot") != cfg.robot:
        raise RunError(f"--init {info.path} trained robot '{rc.get('robot')}', this run is for '{cfg.robot}'")
    if rc.get("controller") != cfg.controller:
        raise RunError(
            f"--init {info.path} trained controller '{rc.get('controller')}', this run is '{cfg.controller}'"
        )
    last = max(rc.get("stages", [1]))
    model = info.path / f"stage{last}" / "model.pt"
    if not model.is_file():
        raise RunError(f"--init {info.path} has no stage{last}/model.pt")
    return model


def _scalar(extras: list[dict], key: str) -> float | None:
    vals = [float(e[key]) for e in extras if key in e]
    return float(np.mean(vals)) if vals else None


LOGGED = (
    "Episode/fall_rate", "Episode/length_s", "Metrics/progress_x", "Metrics/progress_y", "Metrics/progress_yaw",
    "Metrics/track_err_x", "Metrics/still_speed", "Metrics/nan_resets", "Metrics/alive_s", "Curriculum/arm_range",
    "Curriculum/dr_level", "Curriculum/push_level", "Episode/recovering",
)  # fmt: skip


def train(run: Run | None, cfg: TrainLmoConfig, ui, resumed: bool, init_model: Path | None = None,
          dist=None, run_path: Path | None = None) -> dict[str, Any]:  # fmt: skip
    """Train every stage of ``cfg.stages`` in order; each starts from the previous stage's model (the first
    from ``init_model``, the ``--init`` run's model that :func:`check_init` found).

    Under torchrun (``dist`` of several processes) every rank simulates ``num_envs`` environments of its own
    (seed + rank) and the gradients are averaged; rank 0 alone (``run``; None on the others) writes."""
    rank = dist.rank if dist is not None else 0
    torch.manual_seed(cfg.seed + rank)
    torch.set_num_threads(max(1, cfg.threads))
    path = run.path if run is not None else run_path
    assert path is not None
    prev_model = init_model
    summary: dict[str, Any] = {
        "controller": cfg.controller,
        "robot": cfg.robot,
        "backend": cfg.backend,
        "stages": {},
    }
    base_it = 0
    for stage in cfg.stages:
        sdir = path / f"stage{stage}"
        if (sdir / "model.pt").is_file() and (sdir / "policy.json").is_file():  # done in an earlier process
            summary["stages"][str(stage)] = read_stage_summary(sdir)
        else:
            summary["stages"][str(stage)] = train_stage(run, cfg, ui, resumed, stage, base_it, prev_model,
                                                        dist, path)  # fmt: skip
        if dist is not None:
            dist.barrier()  # rank 0's model.pt exists before the next stage starts from it
        prev_model = sdir / "model.pt"
        base_it += cfg.stage_iterations(stage)
    if run is None:  # not rank 0
        return summary
    if dist is not None and dist.world > 1:
        summary["processes"] = dist.world
    last = max(cfg.stages)
    for name in ("policy.onnx", "policy.pt", "policy.json"):
        with run.artifact(name) as tmp:
            shutil.copyfile(run.path / f"stage{last}" / name, tmp)
    plot_curves(run)
    summary["policy"] = str(run.path / "policy.onnx")
    summary["env_steps"] = int(sum(s.get("env_steps", 0) for s in summary["stages"].values()))  # all ranks
    run.write_json("summary.json", summary)
    return summary


def train_stage(
    run: Run | None,
    cfg: TrainLmoConfig,
    ui,
    resumed: bool,
    stage: int,
    base_it: int,
    prev_model: Path | None,
    dist=None,
    path: Path | None = None,
) -> dict[str, Any]:
    """One stage: build the env and runner, resume or initialise, learn, save, export (rank 0 writes)."""
    import dataclasses

    from wbvla_cli.lmo.env import LmoEnv
    from wbvla_cli.lmo.export import export_policy

    rank, world = (dist.rank, dist.world) if dist is not None else (0, 1)
    path = run.path if run is not None else path
    assert path is not None
    sdir = path / f"stage{stage}"
    sdir.mkdir(exist_ok=True)
    n_it = cfg.stage_iterations(stage)
    env_cfg = cfg.env_config(stage)
    # every rank its own episodes; on the warp backend under torchrun, its own GPU when there are GPUs
    sim_device = (
        f"cuda:{dist.local_rank}" if dist is not None and str(dist.device).startswith("cuda") else "auto"
    )
    env = LmoEnv(dataclasses.replace(env_cfg, seed=env_cfg.seed + rank, sim_device=sim_device))
    steps_per_it = env.num_envs * cfg.ppo.num_steps_per_env * world
    t0 = time.time()
    stats = {"collect_s": 0.0, "learn_s": 0.0}
    ck = sdir / "checkpoint.pt"
    holder: dict[str, Any] = {}

    with ui.progress(f"train-lmo {cfg.controller} stage {stage}", n_it) as advance:

        def on_iteration(it, extras, losses, collect, learn, logger) -> None:
            done = it + 1
            stats["collect_s"] += collect
            stats["learn_s"] += learn
            if run is None:  # not rank 0: rank 0 logs and checkpoints
                return
            runner = holder["runner"]
            rec: dict[str, Any] = {
                "stage": stage,
                "iteration": done,
                "mean_reward": float(np.mean(logger.rewbuffer)) if logger.rewbuffer else None,
                "mean_episode_s": float(np.mean(logger.lenbuffer)) * env.dt if logger.lenbuffer else None,
                "collect_s": collect,
                "learn_s": learn,
                "steps_per_s": steps_per_it / max(collect + learn, 1e-9),
                "action_std": float(runner.alg.get_policy().output_std.detach().mean()),
            }
            for key in LOGGED:
                v = _scalar(extras, key)
                if v is not None:
                    rec[key.split("/")[1]] = v
            rec.update({f"loss_{k}": float(v) for k, v in losses.items()})
            run.log_metrics(base_it + done, **rec)
            if done % cfg.checkpoint_every == 0 and done < n_it:
                save_runner(runner, ck, done)
            advance(1)

        # on warp, PPO learns where the rollout lives (observations, rewards and actions never leave the device)
        ppo_device = env.device if env_cfg.backend == "warp" else cfg.device
        runner, used_sym = make_runner(env, cfg.ppo, sdir / "tensorboard", on_iteration, ppo_device, dist)
        holder["runner"] = runner
        start = 0
        if resumed and ck.is_file():
            start = load_weights(runner, ck, full=True)
            if run is not None:
                run.truncate_metrics(base_it + start)
                # the sittings before this one, from their iterations' lines, so that the stage's summary
                # times the whole stage and not only the sitting that finished it
                earlier = [m for m in run.read_metrics() if m.get("stage") == stage]
                prior = {k: sum(float(m.get(k, 0.0)) for m in earlier) for k in ("collect_s", "learn_s")}
                for k, v in prior.items():
                    stats[k] += v
                stats["earlier_s"] = sum(prior.values())
                stats["resumed_at"] = start
            advance(start)
        elif prev_model is not None:
            load_weights(runner, prev_model, full=False)
        runner.current_learning_iteration = start
        if n_it - start > 0:
            runner.learn(n_it - start, init_at_random_ep_len=True)
    if run is None:
        return {}
    save_runner(runner, sdir / "model.pt", n_it)
    export_policy(runner, env, sdir, cfg.controller, stage)
    ck.unlink(missing_ok=True)
    out = {
        "iterations": n_it,
        "env_steps": int(n_it * steps_per_it),
        # a resumed stage: this sitting's wall time plus the earlier sittings' iteration times
        "wall_s": time.time() - t0 + stats.get("earlier_s", 0.0),
        "collect_s": stats["collect_s"],
        "learn_s": stats["learn_s"],
        "symmetry": used_sym,
        "nan_resets": int(env.nan_resets),
        "final": last_metrics(run, stage),
    }
    if "resumed_at" in stats:
        out["resumed_at_iteration"] = int(stats["resumed_at"])
    write_json(sdir / "stage_summary.json", out)
    return out


def read_stage_summary(sdir: Path) -> dict[str, Any]:
    import json

    p = sdir / "stage_summary.json"
    return json.loads(p.read_text()) if p.is_file() else {}


def last_metrics(run: Run, stage: int) -> dict[str, Any]:
    rows = [m for m in run.read_metrics() if m.get("stage") == stage]
    if not rows:
        return {}
    tail = rows[-max(1, len(rows) // 10) :]
    keys = (
        "mean_reward",
        "mean_episode_s",
        "alive_s",
        "fall_rate",
        "progress_x",
        "progress_y",
        "progress_yaw",
        "still_speed",
    )
    out = {}
    for k in keys:
        vals = [r[k] for r in tail if r.get(k) is not None]
        if vals:
            out[k] = float(np.mean(vals))
    return out


def plot_curves(run: Run) -> None:
    from wbvla_cli.plotting import training_curves

    rows = run.read_metrics()
    if not rows:
        return
    with run.artifact("curves.png") as tmp:
        training_curves(tmp, rows)
