"""The ``eval-sim`` stage: load controllers, run a protocol for each, write the table, results and figures."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wbvla_cli.config import require
from wbvla_cli.contracts import CONTROL_DT
from wbvla_cli.errors import ConfigError
from wbvla_cli.evaluation import report
from wbvla_cli.evaluation.protocols import (
    POSTURES,
    PRIMITIVES,
    AccuracyConfig,
    ComsConfig,
    run_accuracy,
    run_coms,
)
from wbvla_cli.lmo import controllers as P
from wbvla_cli.runs import Run
from wbvla_cli.stage import Context, Result, Stage
from wbvla_cli.tasks.evaluate import TaskEvalConfig

METRICS = ("accuracy", "coms", "tasks")


@dataclass(frozen=True)
class EvalSimConfig:
    metric: str = "accuracy"
    policies: tuple[str, ...] = ("stand",)
    trials: int = 10
    robot: str | None = None  # for built-in policies; exported ones name their robot
    arm_motion: str | None = None
    threads: int = 1
    backend: str = "mujoco"  # accuracy/coms: the batched simulator (sim/warp_backend.py make_sim)
    seed: int = 0
    device: str = "cpu"
    accuracy: AccuracyConfig = AccuracyConfig()
    coms: ComsConfig = ComsConfig()
    tasks: TaskEvalConfig = TaskEvalConfig()

    def validate(self) -> None:
        if self.metric not in METRICS:
            from wbvla_cli.config import suggest

            raise ConfigError(
                f"unknown metric '{self.metric}'{suggest(self.metric, METRICS)}; metrics: {', '.join(METRICS)}"
            )
        require(len(self.policies) >= 1, "give at least one --policy")
        require(self.trials >= 1, f"trials must be >= 1 (got {self.trials})")
        require(self.threads >= 1, "threads must be >= 1")
        require(
            self.backend in ("mujoco", "warp"), f"--backend must be mujoco or warp (got {self.backend!r})"
        )
        require(
            self.backend == "mujoco" or self.metric != "tasks",
            "--backend warp runs the accuracy and coms protocols; the task suite runs in C MuJoCo",
        )


@dataclass
class Prepared:
    robot: Any
    scene: Any
    controllers: dict[str, Any]
    clips: Any


def prepare(cfg: EvalSimConfig) -> Prepared:
    """Everything that can fail on bad input, before a run directory exists."""
    from wbvla_cli.robots import registry
    from wbvla_cli.sim.scene import build_scene

    kinds = [P.resolve(p) for p in cfg.policies]
    robots = set()
    for _, path in kinds:
        if path is not None:
            import json

            try:
                robots.add(json.loads((path / "policy.json").read_text())["robot"])
            except (ValueError, KeyError, OSError) as e:
                raise ConfigError(f"--policy {path}: unreadable policy.json ({e})") from None
    if len(robots) > 1:
        raise ConfigError(f"the policies were trained for different robots: {', '.join(sorted(robots))}")
    robot_name = cfg.robot or (robots.pop() if robots else "x2")
    robot = registry.get(robot_name)
    scene = build_scene(robot)
    if cfg.backend == "warp":
        from wbvla_cli.sim.warp_backend import require_warp

        require_warp()  # one line if MuJoCo Warp is not installed, before a run directory exists
    n = len(PRIMITIVES) * cfg.trials if cfg.metric == "accuracy" else len(POSTURES) * cfg.trials
    controllers: dict[str, Any] = {}
    for spec in cfg.policies:
        ctl = P.load(spec, robot, n)
        if isinstance(ctl, P.ExportedController):
            if abs(ctl.physics_dt - scene.model.opt.timestep) > 1e-12 or ctl.decimation != 4:
                raise ConfigError(f"--policy {ctl.path}: trained at {ctl.physics_dt} s x {ctl.decimation}, "
                                  f"the simulator runs {scene.model.opt.timestep} s x 4")  # fmt: skip
        name = ctl.name
        if name in controllers:
            name = (
                f"{ctl.name}@{ctl.path.parent.name if ctl.path.name.startswith('stage') else ctl.path.name}"
            )
        k = 2
        base = name
        while name in controllers:
            name, k = f"{base}-{k}", k + 1
        controllers[name] = ctl
    clips = None
    if cfg.metric == "coms" and robot.arms:
        from wbvla_cli.lmo.arm_motion import read_clip_file
        from wbvla_cli.lmo.env import default_clip_library

        clips = (
            read_clip_file(cfg.arm_motion, width=len(robot.arms))
            if cfg.arm_motion
            else default_clip_library(robot, scene.model, 0)
        )
    return Prepared(robot, scene, controllers, clips)


def run_eval(run: Run, cfg: EvalSimConfig, prep: Prepared, ui) -> dict[str, Any]:
    results: dict[str, Any] = {}
    traces: dict[str, Any] = {}
    dt = CONTROL_DT
    steps = (cfg.accuracy.warmup_s + cfg.accuracy.active_s + cfg.accuracy.settle_s if cfg.metric == "accuracy"
             else cfg.coms.warmup_s + cfg.coms.duration_s) / dt  # fmt: skip
    with ui.progress(f"eval-sim {cfg.metric}", int(round(steps)) * len(prep.controllers)) as advance:
        for name, ctl in prep.controllers.items():
            if cfg.metric == "accuracy":
                out = run_accuracy(prep.scene, ctl, cfg.trials, cfg.accuracy, cfg.seed, cfg.threads, advance,
                                   backend=cfg.backend)  # fmt: skip
            else:
                out = run_coms(prep.scene, ctl, cfg.trials, cfg.coms, prep.clips, cfg.seed, cfg.threads, advance,
                               backend=cfg.backend)  # fmt: skip
            results[name] = out["cells"]
            traces[name] = out["traces"]
    head, rows = report.table_rows(cfg.metric, results)
    with run.artifact("table.md") as tmp:
        tmp.write_text(f"# eval-sim --metric {cfg.metric} (robot {prep.robot.name}, {cfg.trials} trials per cell, seed {cfg.seed})\n\n"
                       + report.markdown(head, rows))  # fmt: skip
    with run.artifact("table.csv") as tmp:
        tmp.write_text(report.csv_text(head, rows))
    if cfg.metric == "accuracy":
        with run.artifact("trajectories.png") as a, run.artifact("yaw.png") as b:
            report.plot_accuracy(a, b, traces)
    else:
        with run.artifact("com_traces.png") as a:
            report.plot_coms(a, traces)
    arrays: dict[str, Any] = {
        f"{n}__{k}": np.asarray(v) for n, tr in traces.items() for k, v in tr.items() if k != "pushes"
    }
    with run.artifact("traces.npz") as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, allow_pickle=False, **arrays)
    summary = {"metric": cfg.metric, "robot": prep.robot.name, "trials": cfg.trials, "seed": cfg.seed,
               "policies": results}  # fmt: skip
    run.write_json("results.json", summary)
    return summary


# ----------------------------------------------------------------------- the stage contract
TASK_OPTIONS = (
    "tasks.task",
    "tasks.variant",
    "tasks.executor",
    "tasks.episodes",
    "tasks.videos",
    "tasks.flag_prior",
)


class EvalSimStage(Stage[EvalSimConfig]):
    """``wbvla eval-sim``: locomotion accuracy and CoM sway (Table 4), or closed-loop task success (Table 2)."""

    name = "eval-sim"
    config = EvalSimConfig

    def overrides(self, given: Mapping[str, Any]) -> dict[str, Any]:
        g = dict(given)
        metric = g.get("metric")
        if metric != "tasks" and any(g.get(k) is not None for k in TASK_OPTIONS):
            raise ConfigError(
                "--task, --variant, --executor, --episodes, --videos and --flag-prior go with --metric tasks"
            )
        if g.get("policies") is None and metric == "tasks":
            g["policies"] = ("scripted",)
        return g

    def default_name(self, cfg: EvalSimConfig) -> str:
        return cfg.metric

    def kind(self, cfg: EvalSimConfig) -> str | None:
        return cfg.metric

    def check(self, cfg: EvalSimConfig) -> Any:
        if cfg.metric == "tasks":
            from wbvla_cli.tasks.evaluate import prepare as prepare_tasks

            return prepare_tasks(cfg.tasks, list(cfg.policies), cfg.robot or "x2")
        return prepare(cfg)

    def inputs(self, cfg: EvalSimConfig, prepared: Any) -> list[dict[str, Any]]:
        from wbvla_cli.fsutil import sha256_file
        from wbvla_cli.tasks import policies as task_policies

        if cfg.metric == "tasks":
            out = [task_policies.input_entry(p) for p in cfg.policies]
            if cfg.tasks.executor.startswith("lmo:"):
                out.append({**P.input_entry(cfg.tasks.executor[4:]), "role": "executor"})
            return out
        out = [P.input_entry(p) for p in cfg.policies]
        if cfg.arm_motion:
            out.append(
                {"file": cfg.arm_motion, "sha256": sha256_file(Path(cfg.arm_motion)), "role": "arm-motion"}
            )
        return out

    def run(self, run: Run, cfg: EvalSimConfig, ctx: Context) -> Result:
        if cfg.metric == "tasks":
            return self._tasks(run, cfg, ctx)
        summary = run_eval(run, cfg, ctx.prepared, ctx.ui)
        head, rows = report.table_rows(cfg.metric, summary["policies"])
        return Result(
            summary={"metric": cfg.metric, "policies": list(summary["policies"])},
            json={"metric": cfg.metric, "robot": summary["robot"], "policies": _public(summary["policies"])},
            table=report.markdown(head, rows),
        )

    def _tasks(self, run: Run, cfg: EvalSimConfig, ctx: Context) -> Result:
        import sys

        from wbvla_cli.tasks import evaluate as E

        # a learned policy or an LMO executor was loaded: --threads bounds its torch threads too, so that
        # several evaluations side by side do not each claim every core
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(cfg.threads)
        summary = E.run_tasks(run, cfg.tasks, list(cfg.policies), ctx.prepared, cfg.seed, ctx.ui)
        per = summary["policies"]
        first = next(iter(per.values()))
        head, rows, _ = E.table_rows(per, cfg.tasks.task_names())
        return Result(
            summary={
                "metric": "tasks",
                "policies": list(per),
                "avg_score": {k: v["avg_score"] for k, v in per.items()},
            },  # fmt: skip
            json={"tasks": first["tasks"], "avg_score": first["avg_score"], "policies": per},
            table=E.markdown(head, rows),
        )


def _public(policies: dict) -> dict:
    """The JSON contract: per cell the statistics, falls and trials (failure reasons stay in results.json)."""
    return {
        n: {
            cell: {k: v for k, v in d.items() if k not in ("failures", "moved_ratio")}
            for cell, d in cells.items()
        }
        for n, cells in policies.items()
    }
