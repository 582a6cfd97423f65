"""Export of a trained LMO policy: ``policy.onnx``, ``policy.pt`` (TorchScript) and the ``policy.json`` sidecar.

The exported graph maps one observation row (1, obs_dim), laid out as the sidecar says, to leg actions
(1, L); it includes the observation normaliser. A robot-side runner computes PD targets as
``default_pose[legs] + action_scale * action`` at ``control_rate_hz``; the arms and waist are not the policy's.
:class:`ExportedPolicy` loads the files back (ONNX Runtime when installed, else TorchScript) for evaluation.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from wbvla_cli.errors import ConfigError

SIDECAR_FORMAT = "wbvla-lmo-policy"
SIDECAR_VERSION = 1


def sidecar(env, controller: str, stage: int) -> dict[str, Any]:
    """Everything a robot-side runner needs, from the environment that trained the policy."""
    robot, cfg = env.robot, env.cfg
    kp, kd, _ = robot.gain_vectors()
    layout = env.observation_layout()
    c = cfg.commands
    command = {
        "mode": c.mode,
        "fields": layout[0]["fields"],
        "nominal_height_m": env.h_nom,
        "height_range_m": [env.h_nom - c.squat_drop_m[1], env.h_nom],
    }
    if c.mode == "discrete":
        command.update(values=[-1, 0, 1], cruise=list(c.cruise), goal=c.goal, v_max=list(c.v_max),
                       shaping={"smoothing": cfg.shaping.smoothing, "alpha": cfg.shaping.alpha})  # fmt: skip
    else:
        command.update(v_max=list(c.v_max))
    return {
        "format": SIDECAR_FORMAT,
        "version": SIDECAR_VERSION,
        "controller": controller,
        "stage": stage,
        "robot": robot.name,
        "command_space": command,
        "observation": {
            "dim": int(env.frame_dim * cfg.history + env.extra_dim),
            "frame_dim": int(env.frame_dim),
            "history": int(cfg.history),
            "history_order": "newest first",
            "frame": layout,
            **({"extra": env.observation_extras()} if env.extra_dim else {}),
            "observed_joints": list(robot.actuated_joints[: len(env.obs_joints)]),
        },
        "action": {
            "dim": int(env.num_actions),
            "joints": list(robot.legs),
            "scale": cfg.action_scale,
            "target": "default_pose[joint] + scale * action",
        },
        "joint_order": list(robot.actuated_joints),
        "default_pose": {
            j: float(v) for j, v in zip(robot.actuated_joints, robot.default_vector(), strict=True)
        },
        "pd_gains": {
            j: {"kp": float(p), "kd": float(d)} for j, p, d in zip(robot.actuated_joints, kp, kd, strict=True)
        },
        "control_rate_hz": 1.0 / env.dt,
        "physics_dt": env.sim.physics_dt,
        "decimation": env.sim.decimation,
        "files": {"onnx": "policy.onnx", "torchscript": "policy.pt"},
    }


def export_onnx(policy, path: Path) -> None:
    """One self-contained ONNX file (opset 18, input ``obs`` (B, D), output ``actions`` (B, L), B dynamic)
    from rsl-rl's export wrapper of the actor (normaliser + MLP + deterministic output)."""
    import inspect
    import warnings

    import torch

    # rsl-rl-lib 5.5.1 takes a verbose flag here, 5.5.2 none
    kw = {"verbose": False} if "verbose" in inspect.signature(policy.as_onnx).parameters else {}
    model = policy.as_onnx(**kw).to("cpu").eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            model.get_dummy_inputs(),
            str(path),
            export_params=True,
            opset_version=18,
            input_names=["obs"],
            output_names=["actions"],
            dynamic_axes={"obs": {0: "batch"}, "actions": {0: "batch"}},
            dynamo=False,
        )


def export_policy(runner, env, out_dir: Path, controller: str, stage: int) -> dict[str, Path]:
    """Write the three files atomically into ``out_dir``; returns their paths."""
    from wbvla_cli.fsutil import atomic_path, write_json

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    with atomic_path(out_dir / "policy.onnx") as tmp:
        export_onnx(runner.alg.get_policy(), tmp)
    paths["onnx"] = out_dir / "policy.onnx"
    with atomic_path(out_dir / "policy.pt") as tmp:
        runner.export_policy_to_jit(str(tmp.parent), tmp.name)
    paths["torchscript"] = out_dir / "policy.pt"
    write_json(out_dir / "policy.json", sidecar(env, controller, stage))
    paths["sidecar"] = out_dir / "policy.json"
    return paths


class ExportedPolicy:
    """An exported policy loaded from its directory (or its ``policy.json``). ``act(obs (B, D)) -> (B, L)``."""

    def __init__(self, path: str | Path, backend: str = "auto"):
        p = Path(path)
        side = p if p.suffix == ".json" else p / "policy.json"
        if not side.is_file():
            raise ConfigError(f"no policy sidecar (policy.json) at {p}")
        try:
            self.meta = json.loads(side.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"policy sidecar {side} is not valid JSON: {e}") from None
        if self.meta.get("format") != SIDECAR_FORMAT:
            raise ConfigError(f"{side} is not a wbvla LMO policy sidecar")
        if self.meta.get("version") != SIDECAR_VERSION:
            raise ConfigError(
                f"{side} is sidecar version {self.meta.get('version')}; this wbvla reads version {SIDECAR_VERSION}"
            )
        self.dir = side.parent
        self.obs_dim = int(self.meta["observation"]["dim"])
        self.act_dim = int(self.meta["action"]["dim"])
        self.backend = backend
        if backend in ("auto", "onnx"):
            try:
                import onnxruntime as ort

                so = ort.SessionOptions()
                so.intra_op_num_threads = 1
                so.inter_op_num_threads = 1
                self._sess = ort.InferenceSession(
                    str(self.dir / "policy.onnx"), so, providers=["CPUExecutionProvider"]
                )
                self.backend = "onnx"
            except ImportError:
                if backend == "onnx":
                    raise ConfigError("onnxruntime is not installed (pip install onnxruntime)") from None
                self.backend = "torchscript"
            except Exception as e:
                raise ConfigError(
                    f"{self.dir / 'policy.onnx'} cannot be loaded: {str(e).splitlines()[0]}"
                ) from None
        if self.backend == "torchscript":
            import torch

            try:
                self._jit = torch.jit.load(str(self.dir / "policy.pt"), map_location="cpu")
            except Exception as e:
                raise ConfigError(
                    f"{self.dir / 'policy.pt'} cannot be loaded: {str(e).splitlines()[0]}"
                ) from None

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"observation must be (B, {self.obs_dim}), got {x.shape}")
        if self.backend == "onnx":
            fixed = self._sess.get_inputs()[0].shape[0]
            if isinstance(fixed, int) and fixed != x.shape[0]:  # exported with a fixed batch of 1
                return np.concatenate([self._sess.run(None, {"obs": x[i : i + 1]})[0] for i in range(len(x))])
            return self._sess.run(None, {"obs": x})[0]
        import torch

        with torch.inference_mode():
            return self._jit(torch.from_numpy(x)).numpy()
