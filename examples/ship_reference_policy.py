"""Ship a trained controller as a named reference policy (how x2-lmo and x2-velocity got into the package).

    python examples/ship_reference_policy.py runs/train-lmo/<run> x2-lmo [REFERENCE_NAME]
    python examples/ship_reference_policy.py runs/train-lmo/<run> REFERENCE_NAME --keep-only

Copies the run's final export (policy.onnx, policy.pt, policy.json) into src/wbvla_cli/reference_controllers/<name>/ with a
training.json record (robot, controller, stages, iterations, environment steps, wall time and CPU hours, the
resolved config), and the run itself without its TensorBoard files into reference/train-lmo/<name>/ (or
<REFERENCE_NAME>/), so that a later run can continue from it (``wbvla train-lmo --init reference/train-lmo/<name> --stage 2``).
``--keep-only`` does the second part alone: a leg kept to continue from, not shipped.

A run that started from another (``--init``) is recorded with the chain of runs before it (``legs``, oldest
first, read from their own directories) and the totals over the chain (``total_env_steps``, ``total_cpu_hours``).

The run-time settings the shipped sidecars carry beyond what was trained (``RUN_TIME``: the recovery latch
measured from a 2 s baseline and held while the tilt is above 0.1; ``STATION_KEEPING``: a zero command walks
back to where it went to zero; docs/model_card_x2.md) are written into the copied policy.json and recorded in
training.json under ``run_time``.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# gait_clock.recovery keys set in the shipped sidecar at run time (trained without): docs/model_card_x2.md
RUN_TIME = {"baseline_s": 2.0, "release_tilt": 0.1}
# command_space.station_keeping (lmo/runtime.py StationKeeper): docs/model_card_x2.md, Station keeping
STATION_KEEPING = {
    "start_m": 0.2,
    "stop_m": 0.05,
    "start_rad": 0.0,
    "stop_rad": 0.05,
    "anchor": "lag",
    "follow_s": 2.0,
    "settle_s": 1.0,
    "give_up_s": 3.0,
}


def apply_run_time(meta: dict) -> dict:
    """Write RUN_TIME into a sidecar's recovery latch (if it has one) and station keeping, in place; the
    record for training.json."""
    clock = next((f for f in meta["observation"]["frame"] if f["name"] == "gait_clock"), None)
    if clock is None or not clock.get("recovery"):
        return {}
    clock["recovery"].update(RUN_TIME)
    meta["command_space"]["station_keeping"] = dict(STATION_KEEPING)
    return {f"gait_clock.recovery.{k}": v for k, v in RUN_TIME.items()} | {
        "command_space.station_keeping": dict(STATION_KEEPING),
        "why": "docs/model_card_x2.md, The recovery latch from a baseline; Station keeping",
    }


def record(run: Path) -> dict:
    cfg = json.loads((run / "config.json").read_text())
    man = json.loads((run / "manifest.json").read_text())
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x.strip()]
    steps = (
        len(rows) * int(cfg["num_envs"]) * int(cfg["ppo"]["num_steps_per_env"])
    )  # one row per PPO iteration
    wall = sum(float(r.get("collect_s", 0.0)) + float(r.get("learn_s", 0.0)) for r in rows)
    threads = int(cfg.get("threads", 1))
    return {
        "robot": cfg["robot"],
        "controller": cfg["controller"],
        "stages": cfg["stages"],
        "iterations": {
            f"stage{k}": (cfg.get("iterations_stage2") or cfg["iterations"]) if k == 2 else cfg["iterations"]
            for k in cfg["stages"]
        },
        "num_envs": cfg["num_envs"],
        "env_steps": steps,
        "train_wall_s": round(wall, 1),
        "threads": threads,
        "cpu_hours": round(wall * threads / 3600, 3),
        "git_commit": man.get("git_commit"),
        "started": man.get("started"),
        "config": cfg,
        "final_metrics": rows[-1] if rows else {},
    }


def earlier_legs(rec: dict) -> list[dict]:
    """The runs a run (its record) was --init'ed from, oldest first, each recorded without its config."""
    legs = []
    init = rec["config"].get("init")
    while init and (REPO / init / "config.json").is_file():
        leg = record(REPO / init)
        leg["run"] = init
        legs.append(leg)
        init = leg.pop("config").get("init")
    return legs[::-1]


def keep_run(run: Path, ref: Path) -> None:
    """Copy a run into reference/train-lmo/ without its TensorBoard files and checkpoints (its stage exports
    and final model.pt stay: ``--init`` continues from them), its manifest and summary made run-relative."""
    if ref.exists():
        shutil.rmtree(ref)
    shutil.copytree(run, ref, ignore=shutil.ignore_patterns("tensorboard", "checkpoint.pt", "checkpoints"))
    # the manifest names this machine's paths: keep the command as a user would type it
    man = json.loads((ref / "manifest.json").read_text())
    typed = {"--runs-root": "runs", "--resume": f"runs/train-lmo/{run.name}"}  # a resume named the run's path

    def as_typed(argv: list[str]) -> list[str]:
        out = [Path(a).name if i == 0 else a for i, a in enumerate(argv)]
        for i, a in enumerate(out[:-1]):
            if a in typed:
                out[i + 1] = typed[a]
        return out

    man["argv"] = as_typed(list(man.get("argv", [])))
    for r in man.get("resumes", []):
        r["argv"] = as_typed(list(r.get("argv", [])))
    man.get("host", {}).pop("hostname", None)
    (ref / "manifest.json").write_text(json.dumps(man, indent=2) + "\n")
    for f in ("manifest.json", "summary.json"):  # outputs named by absolute path: make them run-relative
        p = ref / f
        if p.is_file():
            p.write_text(p.read_text().replace(str(run.resolve()) + "/", "").replace(str(run) + "/", ""))
    from wbvla_cli import fsutil

    marker = json.loads((ref / "COMPLETE").read_text())
    marker["manifest_sha256"] = fsutil.sha256_file(ref / "manifest.json")
    (ref / "COMPLETE").write_text(json.dumps(marker) + "\n")


def main() -> None:
    args = [a for a in sys.argv[1:] if a != "--keep-only"]
    if len(args) not in (2, 3) or not (Path(args[0]) / "COMPLETE").is_file():
        sys.exit("usage: ship_reference_policy.py RUN NAME [REFERENCE_NAME] [--keep-only] (RUN: a complete "
                 "train-lmo run)")  # fmt: skip
    run, name = Path(args[0]), args[1]
    ref = REPO / "reference" / "train-lmo" / (args[2] if len(args) > 2 else name)
    if "--keep-only" in sys.argv:  # a leg kept to continue from, not shipped
        keep_run(run, ref)
        print(json.dumps({"run": str(ref.relative_to(REPO))}))
        return
    cfg = json.loads((run / "config.json").read_text())
    last = max(cfg["stages"])
    export = run / f"stage{last}"
    dst = REPO / "src" / "wbvla_cli" / "reference_controllers" / name
    dst.mkdir(parents=True, exist_ok=True)
    for f in ("policy.onnx", "policy.pt", "policy.json"):
        shutil.copy2(export / f, dst / f)
    rec = record(run)
    meta = json.loads((dst / "policy.json").read_text())
    run_time = apply_run_time(meta)
    (dst / "policy.json").write_text(json.dumps(meta, indent=2) + "\n")
    if run_time:
        rec["run_time"] = run_time
    this = {k: v for k, v in rec.items() if k != "config"}
    legs = [
        *earlier_legs(rec),
        {**this, "run": str(ref.relative_to(REPO))},
    ]  # where this run is kept from now on
    if len(legs) > 1:
        rec["legs"] = legs
        rec["total_env_steps"] = sum(x["env_steps"] for x in legs)
        rec["total_cpu_hours"] = round(sum(x["cpu_hours"] for x in legs), 3)
    (dst / "training.json").write_text(json.dumps(rec, indent=2) + "\n")
    keep_run(run, ref)
    print(json.dumps({"policy": str(dst.relative_to(REPO)), "run": str(ref.relative_to(REPO))}))


if __name__ == "__main__":
    main()
