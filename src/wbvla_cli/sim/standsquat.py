"""The ``sim`` stage: a robot standing, squatting and rising under PD in the batched simulator.

It is the foundation's end-to-end check that a robot spec, its MJCF, the PD actuators, the batched
simulator and the head camera work together. Joint targets are gravity-compensated
(:func:`~wbvla_cli.robots.posture.compensated_targets`) and blended with a minimum-jerk profile.
The simulation is checkpointed; video frames are rendered afterwards from the recorded trajectory,
so a resumed run produces the same video as an uninterrupted one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from wbvla_cli.config import require
from wbvla_cli.runs import Run
from wbvla_cli.stage import Context, Result, Stage


@dataclass(frozen=True)
class SimDemoConfig:
    robot: str = "x2"
    motion: Literal["stand", "squat", "stand-squat"] = "stand-squat"
    num_envs: int = 1
    threads: int = 1
    decimation: int = 4
    stand_s: float = 10.0
    squat_drop_m: float = 0.22
    down_s: float = 2.0
    hold_s: float = 2.0
    up_s: float = 2.0
    settle_s: float = 2.0
    randomize: bool = False
    backend: str = "mujoco"  # mujoco (C MuJoCo on CPU threads) or warp (MuJoCo Warp, GPU or CPU)
    video: bool = True
    video_size: int = 224
    video_fps: int = 25
    props: bool = True
    checkpoint_every_s: float = 2.0
    seed: int = 0
    device: str = "cpu"

    def validate(self) -> None:
        require(self.num_envs >= 1, f"num_envs must be >= 1 (got {self.num_envs})")
        require(self.threads >= 1, f"threads must be >= 1 (got {self.threads})")
        require(self.decimation >= 1, f"decimation must be >= 1 (got {self.decimation})")
        for k in ("stand_s", "down_s", "hold_s", "up_s", "settle_s"):
            require(getattr(self, k) >= 0, f"{k} must be >= 0")
        require(
            0.0 < self.squat_drop_m < 0.6, f"squat_drop_m must lie in (0, 0.6) m (got {self.squat_drop_m})"
        )
        require(16 <= self.video_size <= 1024, "video_size must lie in [16, 1024]")
        require(1 <= self.video_fps <= 100, "video_fps must lie in [1, 100]")
        require(self.checkpoint_every_s > 0, "checkpoint_every_s must be > 0")
        require(
            self.backend in ("mujoco", "warp"), f"--backend must be mujoco or warp (got {self.backend!r})"
        )


def phases(cfg: SimDemoConfig) -> list[tuple[str, float, float]]:
    seq = []
    if cfg.motion in ("stand", "stand-squat"):
        seq.append(("stand", cfg.stand_s))
    if cfg.motion in ("squat", "stand-squat"):
        seq += [
            ("squat down", cfg.down_s),
            ("hold", cfg.hold_s),
            ("rise", cfg.up_s),
            ("settle", cfg.settle_s),
        ]
    out, t = [], 0.0
    for name, dur in seq:
        out.append((name, t, t + dur))
        t += dur
    return out


def _min_jerk(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x**3 * (10 - 15 * x + 6 * x * x)


def squat_fraction(cfg: SimDemoConfig, t: float) -> float:
    """0 at the standing pose, 1 at the squat pose, at time t (s)."""
    for name, a, b in phases(cfg):
        if a <= t < b or (name == "settle" and t >= a):
            if name == "squat down":
                return _min_jerk((t - a) / max(b - a, 1e-9))
            if name == "hold":
                return 1.0
            if name == "rise":
                return 1.0 - _min_jerk((t - a) / max(b - a, 1e-9))
            return 0.0
    return 0.0


def default_props():
    from wbvla_cli.sim.scene import Prop

    return (
        Prop("table", pos=(1.1, 0.0)),
        Prop("box", pos=(0.95, 0.15), z=0.75, size=(0.1, 0.12, 0.08)),
        Prop("carton", pos=(0.9, -0.85)),
        Prop("cart", pos=(2.2, 0.9), yaw=0.6),
    )


def check(cfg: SimDemoConfig) -> None:
    """Fail fast, before a run directory exists: the robot loads and the squat posture is reachable."""
    from wbvla_cli import robots
    from wbvla_cli.robots.posture import squat_pose
    from wbvla_cli.sim.scene import build_scene

    scene = build_scene(robots.get(cfg.robot))
    if cfg.motion != "stand":
        squat_pose(scene, cfg.squat_drop_m)
    if cfg.backend == "warp":
        from wbvla_cli.sim.warp_backend import require_warp

        require_warp()  # installed, or one line saying how


def run_stand_squat(run: Run, cfg: SimDemoConfig, ui, resumed: bool) -> dict[str, Any]:
    from wbvla_cli import plotting, robots
    from wbvla_cli.robots.posture import compensated_targets, squat_pose
    from wbvla_cli.sim.scene import SceneSpec, build_scene
    from wbvla_cli.sim.warp_backend import make_sim

    spec = robots.get(cfg.robot)
    scene = build_scene(spec, SceneSpec(props=default_props() if cfg.props else ()))
    extra: dict[str, Any] = {"threads": cfg.threads} if cfg.backend == "mujoco" else {"device": "auto"}
    extra["max_action_delay"] = 2
    sim = make_sim(cfg.backend, scene, cfg.num_envs, decimation=cfg.decimation, **extra)
    rng = np.random.default_rng(cfg.seed)
    if cfg.randomize:
        from wbvla_cli.sim.randomization import DomainRandomization, Randomizer

        Randomizer(
            sim,
            DomainRandomization(
                link_mass_scale=(0.9, 1.1),
                friction=(0.6, 1.2),
                kp_scale=(0.9, 1.1),
                actuation_offset_rad=0.01,
                action_delay_steps=(0, 2),
            ),
            rng,
        ).apply()
    stand_t = compensated_targets(scene, spec.default_vector())
    squat_q = squat_pose(scene, cfg.squat_drop_m) if cfg.motion != "stand" else spec.default_vector()
    squat_t = compensated_targets(scene, squat_q)
    total_s = phases(cfg)[-1][2]
    n_steps = int(round(total_s / sim.control_dt))
    N = cfg.num_envs
    traces = {
        "pelvis_z": np.zeros((n_steps, N)),
        "com": np.zeros((n_steps, N, 3)),
        "tilt": np.zeros((n_steps, N)),
        "qpos_env0": np.zeros((n_steps, scene.model.nq)),
    }
    start = 0
    ck = run.latest_checkpoint() if resumed else None
    if ck is not None:
        start = int(ck.state["step"])
        sim.set_state(ck.tensors["sim_state"])
        for key in traces:
            traces[key][:start] = ck.tensors[key][:start]
        run.truncate_metrics(start)
        ui.info(f"resumed at step {start} of {n_steps}")
    ck_every = max(1, int(round(cfg.checkpoint_every_s / sim.control_dt)))
    log_every = max(1, int(round(1.0 / sim.control_dt)))
    with ui.progress(f"sim {spec.name} {cfg.motion}", n_steps - start) as advance:
        for k in range(start, n_steps):
            a = squat_fraction(cfg, k * sim.control_dt)
            targets = np.broadcast_to((1 - a) * stand_t + a * squat_t, (N, sim.nj))
            sim.step(targets)
            traces["pelvis_z"][k] = sim.base_pos[:, 2]
            traces["com"][k] = sim.com
            traces["tilt"][k] = np.arccos(np.clip(-sim.projected_gravity[:, 2], -1, 1))
            traces["qpos_env0"][k] = sim.qpos[0]
            if (k + 1) % log_every == 0:
                run.log_metrics(
                    k + 1,
                    time_s=(k + 1) * sim.control_dt,
                    pelvis_z_mean=float(traces["pelvis_z"][k].mean()),
                    tilt_max_rad=float(traces["tilt"][k].max()),
                    squat_fraction=a,
                )
            if (k + 1) % ck_every == 0 and k + 1 < n_steps:
                run.save_checkpoint(k + 1, {"sim_state": sim.get_state(), **traces}, {"n_steps": n_steps})
            advance(1)

    t = (np.arange(n_steps) + 1) * sim.control_dt
    ph = phases(cfg)
    z = traces["pelvis_z"]
    z_stand_ref = z[max(0, int(ph[0][2] / sim.control_dt) - 1)] if cfg.motion != "squat" else z[0]
    fell = (z.min(axis=0) < 0.6 * z[0]) | (traces["tilt"].max(axis=0) > 0.6)
    summary_envs: dict[str, Any] = {"fell": fell.tolist()}
    stand_mask = t <= ph[0][2] if ph[0][0] == "stand" else t < 0
    if stand_mask.any():
        c = traces["com"][stand_mask][:, :, :2]
        summary_envs["stand_com_sway_m"] = np.sqrt(((c - c.mean(axis=0)) ** 2).sum(-1).mean(axis=0)).tolist()
        summary_envs["stand_pelvis_z_drift_m"] = (z[stand_mask][-1] - z[stand_mask][0]).tolist()
    if cfg.motion != "stand":
        hold = next(p for p in ph if p[0] == "hold")
        hold_mask = (t >= hold[1]) & (t <= hold[2])
        depth = z_stand_ref - z[hold_mask].min(axis=0) if hold_mask.any() else np.zeros(N)
        summary_envs["squat_depth_m"] = depth.tolist()
        summary_envs["final_height_error_m"] = (z[-1] - z_stand_ref).tolist()

    with run.artifact("trajectory.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, time=t, **traces)  # type: ignore[arg-type]
    title = f"{spec.name}: {cfg.motion} (env 0 of {N})"
    with run.artifact("com.png") as tmp:
        plotting.com_plot(tmp, t, traces["com"][:, 0], z[:, 0], ph, title)
    if cfg.video:
        from wbvla_cli.sim.render import render_trajectory
        from wbvla_cli.sim.video import write_mp4

        stride = max(1, int(round(1.0 / (cfg.video_fps * sim.control_dt))))
        q = traces["qpos_env0"][::stride]
        fps = 1.0 / (stride * sim.control_dt)
        with ui.progress("render head camera", len(q)) as advance:
            frames = render_trajectory(
                scene.model, q, cfg.video_size, cfg.video_size, spec.head_camera.name, advance
            )
        with run.artifact("head_camera.mp4") as tmp:
            write_mp4(tmp, frames, fps)
        with run.artifact("head_camera_sheet.png") as tmp:
            idx = np.linspace(0, len(frames) - 1, 8).astype(int)
            plotting.contact_sheet(tmp, frames[idx], cols=8, title=f"{spec.name} head camera")
    summary = {
        "robot": spec.name,
        "backend": cfg.backend,
        "motion": cfg.motion,
        "num_envs": N,
        "sim_seconds": total_s,
        "control_hz": 1.0 / sim.control_dt,
        "physics_hz": 1.0 / sim.physics_dt,
        "falls": int(fell.sum()),
        "stood": bool(not fell.any()),
        "pelvis_z_start_m": float(z[0, 0]),
    }
    if "squat_depth_m" in summary_envs:
        summary["squat_depth_m_min"] = float(np.min(summary_envs["squat_depth_m"]))
        summary["final_height_error_m_max"] = float(np.max(np.abs(summary_envs["final_height_error_m"])))
    if "stand_com_sway_m" in summary_envs:
        summary["stand_com_sway_m_max"] = float(np.max(summary_envs["stand_com_sway_m"]))
    run.write_json("summary.json", {**summary, "per_env": summary_envs})
    return summary


class SimStage(Stage[SimDemoConfig]):
    """``wbvla sim``: the foundation check (stand, squat, head camera)."""

    name = "sim"
    config = SimDemoConfig

    def default_name(self, cfg: SimDemoConfig) -> str:
        return Path(cfg.robot).stem[:32] or "run"

    def check(self, cfg: SimDemoConfig) -> None:
        check(cfg)

    def run(self, run: Run, cfg: SimDemoConfig, ctx: Context) -> Result:
        summary = run_stand_squat(run, cfg, ctx.ui, ctx.resumed)
        msg = f"falls={summary['falls']}" + (
            f" squat depth={summary['squat_depth_m_min']:.3f} m" if "squat_depth_m_min" in summary else ""
        )
        return Result(summary=summary, json=summary, message=msg)
