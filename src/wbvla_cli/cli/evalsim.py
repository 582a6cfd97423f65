"""`wbvla eval-sim`: the paper's MuJoCo locomotion-accuracy and CoM-sway protocols (App. B.4, Table 4)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from wbvla_cli.cli import common as c


def eval_sim(
    metric: Annotated[str | None, typer.Option("--metric", help="accuracy or coms.")] = None,
    policy: Annotated[
        list[str] | None,
        typer.Option(
            "--policy", help="stand (built in), a train-lmo run, an export dir or policy.json; repeatable."
        ),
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
    overrides = {
        "metric": metric,
        "policies": list(policy) if policy else None,
        "trials": trials,
        "robot": robot,
        "arm_motion": str(arm_motion) if arm_motion is not None else None,
        "threads": threads,
        "seed": seed,
        "device": c.resolve_device(device) if device is not None else None,
    }
    holder = {}

    def check(cfg: EvalSimConfig) -> None:
        holder["prep"] = prepare(cfg)

    run, cfg, resumed = c.start_run("eval-sim", EvalSimConfig, common, overrides, default_name=metric or "accuracy",
                                    kind=metric or "accuracy", check=check)  # fmt: skip
    prep = holder.get("prep") or prepare(cfg)
    ui = c.UI(common)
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


def _public(policies: dict) -> dict:
    """The JSON contract: per cell the statistics, falls and trials (failure reasons stay in results.json)."""
    return {
        n: {
            cell: {k: v for k, v in d.items() if k not in ("failures", "moved_ratio")}
            for cell, d in cells.items()
        }
        for n, cells in policies.items()
    }
