"""`wbvla eval-sim`: the paper's MuJoCo locomotion-accuracy and CoM-sway protocols (App. B.4, Table 4), and
closed-loop task success on the simulated task suite (Table 2 protocol, App. B.3)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from wbvla_cli.cli import common as c
from wbvla_cli.errors import ConfigError


def eval_sim(
    metric: Annotated[str | None, typer.Option("--metric", help="accuracy, coms or tasks.")] = None,
    policy: Annotated[
        list[str] | None,
        typer.Option(
            "--policy",
            help="accuracy/coms: stand, a train-lmo run, an export dir or policy.json. tasks: scripted, "
            "python:MODULE:FACTORY or a finetune run. Repeatable.",
        ),
    ] = None,
    task: Annotated[
        str | None,
        typer.Option("--task", help="tasks: bag-packing, box-loading, cart-pushing, pick-place or all."),
    ] = None,
    variant: Annotated[
        str | None, typer.Option("--variant", help="tasks: the task variant (default).")
    ] = None,
    executor: Annotated[
        str | None, typer.Option("--executor", help="tasks: kinematic (default) or lmo:RUN.")
    ] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", help="tasks: episodes per task.")] = None,
    videos: Annotated[
        int | None, typer.Option("--videos", help="tasks: episodes per task recorded as MP4 (default 1).")
    ] = None,
    trials: Annotated[int | None, typer.Option("--trials", help="Trials per table cell.")] = None,
    robot: Annotated[
        str | None, typer.Option("--robot", help="Robot for built-in policies (x2 default).")
    ] = None,
    arm_motion: Annotated[
        Path | None,
        typer.Option("--arm-motion", help="aligned_joints.h5-layout arm clips (coms; default: built in)."),
    ] = None,
    threads: Annotated[int | None, typer.Option("--threads", help="Simulation threads.")] = None,
    runs_root: c.RunsRoot = Path("runs"),
    name: c.Name = None,
    resume: c.Resume = None,
    seed: c.Seed = None,
    device: c.Device = None,
    config: c.ConfigFile = None,
    quiet: c.Quiet = False,
    json: c.Json = False,
) -> None:
    from wbvla_cli.evaluation.stage import EvalSimConfig, prepare, run_eval

    common = c.Common(runs_root=runs_root, name=name, resume=resume, config=config, quiet=quiet, json=json)
    task_opts = {
        "task": task,
        "variant": variant,
        "executor": executor,
        "episodes": episodes,
        "videos": videos,
    }
    if metric != "tasks" and any(v is not None for v in task_opts.values()):
        raise ConfigError("--task, --variant, --executor, --episodes and --videos go with --metric tasks")
    overrides = {
        "metric": metric,
        "policies": list(policy) if policy else (["scripted"] if metric == "tasks" else None),
        "tasks": {k: v for k, v in task_opts.items() if v is not None} or None,
        "trials": trials,
        "robot": robot,
        "arm_motion": str(arm_motion) if arm_motion is not None else None,
        "threads": threads,
        "seed": seed,
        "device": c.resolve_device(device) if device is not None else None,
    }
    holder = {}

    def check(cfg: EvalSimConfig) -> None:
        if cfg.metric == "tasks":
            from wbvla_cli.tasks.evaluate import prepare as prepare_tasks

            holder["robot"] = prepare_tasks(cfg.tasks, list(cfg.policies), cfg.robot or "x2")
        else:
            holder["prep"] = prepare(cfg)

    run, cfg, resumed = c.start_run("eval-sim", EvalSimConfig, common, overrides, default_name=metric or "accuracy",
                                    kind=metric or "accuracy", check=check)  # fmt: skip
    ui = c.UI(common)
    if cfg.metric == "tasks":
        _run_tasks(run, cfg, holder, ui, json, quiet)
        return
    prep = holder.get("prep") or prepare(cfg)
    summary = run_eval(run, cfg, prep, ui)
    run.finish({"metric": cfg.metric, "policies": list(summary["policies"])})
    if json:
        c.emit_json({"run_dir": str(run.path), "metric": cfg.metric, "robot": summary["robot"],
                     "policies": _public(summary["policies"])})  # fmt: skip
    elif not quiet:
        from wbvla_cli.evaluation import report

        head, rows = report.table_rows(cfg.metric, summary["policies"])
        ui.console.print(report.markdown(head, rows), soft_wrap=True, markup=False)
        ui.info(f"[green]done[/green] {run.path}")


def _run_tasks(run, cfg, holder: dict, ui, as_json: bool, quiet: bool) -> None:
    from wbvla_cli.tasks import evaluate as E

    robot = holder.get("robot") or E.prepare(cfg.tasks, list(cfg.policies), cfg.robot or "x2")
    summary = E.run_tasks(run, cfg.tasks, list(cfg.policies), robot, cfg.seed, ui)
    per = summary["policies"]
    first = next(iter(per.values()))
    run.finish(
        {"metric": "tasks", "policies": list(per), "avg_score": {k: v["avg_score"] for k, v in per.items()}}
    )
    if as_json:
        c.emit_json({"run_dir": str(run.path), "tasks": first["tasks"], "avg_score": first["avg_score"],
                     "policies": per})  # fmt: skip
    elif not quiet:
        head, rows, _ = E.table_rows(per, cfg.tasks.task_names())
        ui.console.print(E.markdown(head, rows), soft_wrap=True, markup=False)
        ui.info(f"[green]done[/green] {run.path}")


def _public(policies: dict) -> dict:
    """The JSON contract: per cell the statistics, falls and trials (failure reasons stay in results.json)."""
    return {
        n: {
            cell: {k: v for k, v in d.items() if k not in ("failures", "moved_ratio")}
            for cell, d in cells.items()
        }
        for n, cells in policies.items()
    }
