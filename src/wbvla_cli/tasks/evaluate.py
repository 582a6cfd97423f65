"""``eval-sim --metric tasks``: closed-loop task success with the paper's protocol (App. B.3), Table-2 style.

Episode ``k`` of a task draws its layout from ``default_rng([seed, k])``, so every policy and executor meets
the same scenes. Writes into the run directory::

    table.md, table.csv      x/N per subgoal per policy and the average score (Table 2)
    durations.md             mean duration of successful subgoals, simulated seconds (App. C "execution time")
    episodes.jsonl           one line per episode: policy, task, variant, seed, subgoals, reason
    results.json             the summary (the --json object, per policy)
    tasks.png                success rate per subgoal, one bar per policy
    keyframes.png            six frames of each task's first recorded episode (head and third-person view)
    videos/<policy>/<task>-<k>.mp4   the first episodes: head camera beside a third-person camera
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from wbvla_cli import tasks as T
from wbvla_cli.errors import ConfigError
from wbvla_cli.tasks import executors, policies
from wbvla_cli.tasks.episode import POLICY_HZ, EpisodeResult, run_episode
from wbvla_cli.tasks.world import THIRD_PERSON, TaskWorld


@dataclass(frozen=True)
class TaskEvalConfig:
    task: str = "all"
    variant: str = "default"
    executor: str = "kinematic"
    episodes: int = 10
    videos: int = 1  # episodes per task and policy recorded as MP4
    size: int = 128  # head-camera resolution given to image policies (and recorded)
    flag_prior: str = ""  # finetune runs: the flags decoded with the prior B[:onset|:first]; "": the argmax

    def task_names(self) -> list[str]:
        return list(T.names()) if self.task == "all" else [self.task]

    def validate(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"--episodes must be >= 1 (got {self.episodes})")
        if self.videos < 0:
            raise ConfigError("--videos must be >= 0")
        if not 16 <= self.size <= 1024:
            raise ConfigError("--size must be in [16, 1024]")
        for name in self.task_names():
            T.check_variant(T.get(name), self.variant)  # every task has "default"
        if self.flag_prior:
            from wbvla_cli.finetune.policy import parse_flag_prior

            parse_flag_prior(self.flag_prior)


def prepare(cfg: TaskEvalConfig, policy_specs: list[str], robot_name: str):
    """Everything that can fail on bad input: tasks, variants, policies and the executor."""
    from wbvla_cli.robots import registry
    from wbvla_cli.tasks.world import check_robot

    cfg.validate()
    robot = registry.get(robot_name)
    check_robot(robot)
    for spec in policy_specs:
        if cfg.flag_prior and not policies.is_run(spec):
            where = (
                " (a policy server decodes its own flags: give --flag-prior to serve)"
                if spec.startswith("zmq:")
                else ""
            )
            raise ConfigError(
                f"--flag-prior decodes a finetune run's flags; --policy {spec} is not one{where}"
            )
        size = policies.check(spec, robot.name)
        if size and size != cfg.size:
            raise ConfigError(f"--policy {spec} reads {size}px head images; give --size {size}")
    executors.make(
        cfg.executor, robot
    )  # a controller of another robot or one that does not load: refused here
    return robot


def _video_frames(world: TaskWorld, frames: list[np.ndarray]) -> None:
    import cv2

    head = world.render(world.robot.head_camera.name, 240, 240)
    third = world.render(THIRD_PERSON, 320, 240)
    img = np.concatenate([head, third], axis=1)
    cv2.putText(
        img,
        f"t = {world.time:5.1f} s",
        (248, 20),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    frames.append(img)


def _policy_name(spec: str, taken: set[str]) -> str:
    from pathlib import Path

    base = (
        spec
        if spec == "scripted"
        else spec[len("python:") :]
        if spec.startswith("python:")
        else Path(spec).name
    )
    name, k = base, 2
    while name in taken:
        name, k = f"{base}-{k}", k + 1
    return name


def summarise(results: list[EpisodeResult], task_names: list[str]) -> dict[str, Any]:
    """{"tasks": {task: {subgoal: {success, episodes, rate, mean_duration_s}}}, "avg_score"}"""
    out: dict[str, Any] = {}
    rates = []
    for name in task_names:
        task = T.get(name)
        rs = [r for r in results if r.task == name]
        cells = {}
        for sg in task.subgoals:
            ok = [r.subgoals[sg] for r in rs if r.subgoals[sg]["success"]]
            dur = [s["duration_s"] for s in ok]
            n = len(rs)
            cells[sg] = {"success": len(ok), "episodes": n, "rate": round(len(ok) / max(n, 1), 4),
                         "mean_duration_s": round(float(np.mean(dur)), 3) if dur else None}  # fmt: skip
            rates.append(len(ok) / max(n, 1))
        out[name] = cells
    return {"tasks": out, "avg_score": round(float(np.mean(rates)) if rates else 0.0, 4)}


def run_tasks(run, cfg: TaskEvalConfig, policy_specs: list[str], robot, seed: int, ui) -> dict[str, Any]:
    from wbvla_cli.sim.video import write_mp4

    names = cfg.task_names()
    per_policy: dict[str, dict[str, Any]] = {}
    lines: list[str] = []
    total = len(policy_specs) * len(names) * cfg.episodes
    executor = executors.make(cfg.executor, robot)
    sheet_rows: list[tuple[str, np.ndarray]] = []
    with ui.progress("eval-sim tasks (episodes)", total) as advance:
        for spec in policy_specs:
            pname = _policy_name(spec, set(per_policy))
            results: list[EpisodeResult] = []
            for name in names:
                task = T.get(name)
                policy = policies.make(spec, task, robot, flag_prior=cfg.flag_prior)
                variant = cfg.variant
                for k in range(cfg.episodes):
                    layout = task.layout(np.random.default_rng([seed, k]), variant, k)
                    world = TaskWorld(robot, layout)
                    frames: list[np.ndarray] = []
                    video = (lambda w, f=frames: _video_frames(w, f)) if k < cfg.videos else None
                    try:
                        r = run_episode(task, world, policy, executor, variant=variant, seed=seed, episode=k,
                                        image_size=cfg.size, video=video)  # fmt: skip
                    finally:
                        if frames:
                            _video_frames(world, frames)
                        world.close()
                    results.append(r)
                    lines.append(json.dumps({"policy": pname, "executor": executor.name, **r.to_json()}))
                    if frames and k == 0:
                        sheet_rows.append((f"{pname}: {name}", np.asarray(frames)))
                    if frames:
                        rel = f"videos/{pname}/{name}-{k:03d}.mp4"
                        (run.path / rel).parent.mkdir(parents=True, exist_ok=True)
                        with run.artifact(rel) as tmp:
                            write_mp4(tmp, np.asarray(frames), POLICY_HZ)
                    advance(1)
            per_policy[pname] = {**summarise(results, names), "failures": failures(results, names)}
    with run.artifact("episodes.jsonl") as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    head, rows, drows = table_rows(per_policy, names)
    prior = f", flag prior {cfg.flag_prior}" if cfg.flag_prior else ""
    title = f"eval-sim --metric tasks (robot {robot.name}, executor {cfg.executor}, variant {cfg.variant}, {cfg.episodes} episodes, seed {seed}{prior})"
    with run.artifact("table.md") as tmp:
        tmp.write_text(f"# {title}\n\n" + markdown(head, rows))
    with run.artifact("table.csv") as tmp:
        tmp.write_text("\n".join(",".join(str(c) for c in r) for r in [head, *rows]) + "\n")
    with run.artifact("durations.md") as tmp:
        tmp.write_text(
            f"# Mean duration of successful subgoals (simulated s); {title}\n\n" + markdown(head[:-1], drows)
        )
    fl = [f"# Failed episodes by reason; {title}", ""]
    for pname, s in per_policy.items():
        fl += [f"## {pname}", "", "| task | reason | episodes |", "|---|---|---|"]
        fl += [f"| {t} | {k} | {n} |" for t, kinds in s["failures"].items() for k, n in sorted(kinds.items())]
        fl.append("")
    with run.artifact("failures.md") as tmp:
        tmp.write_text("\n".join(fl) + "\n")
    with run.artifact("tasks.png") as tmp:
        plot(tmp, per_policy, names)
    if sheet_rows:
        with run.artifact("keyframes.png") as tmp:
            keyframes(tmp, sheet_rows)
    summary = {"robot": robot.name, "executor": cfg.executor, "variant": cfg.variant, "episodes": cfg.episodes,
               "seed": seed, "flag_prior": cfg.flag_prior or None, "policies": per_policy}  # fmt: skip
    run.write_json("results.json", summary)
    return summary


def failure_kind(reason: str) -> str:
    """A failed episode's reason, grouped (paper App. failure statistics): what failed, not the numbers."""
    import re

    if not reason:
        return ""
    m = re.match(r"time limit \(.*?\) reached before ([^:\s]+)(?:: ([^:]+))?", reason)
    if m:  # with the episode's diagnosis (episode.Reach): missed grasp, never reached, held not completed
        return f"timed out before {m.group(1)}" + (f" ({m.group(2)})" if m.group(2) else "")
    for prefix, kind in (("the robot fell", "fell"), ("arm target out of range", "arm target out of range"),
                         ("gripper closure out of", "gripper out of range"), ("locomotion flags", "flags out of range"),
                         ("stance height", "stance height out of range"), ("the policy raised", "policy error"),
                         ("the simulation diverged", "simulation diverged"), ("the policy output a non-finite",
                         "non-finite action")):  # fmt: skip
        if reason.startswith(prefix):
            return kind
    return reason.split(":")[0]


def failures(results: list[EpisodeResult], names: list[str]) -> dict[str, dict[str, int]]:
    """{task: {failure kind: episodes}} of the failed episodes."""
    out: dict[str, dict[str, int]] = {n: {} for n in names}
    for r in results:
        k = failure_kind(r.reason) if not r.success else ""
        if k:
            out[r.task][k] = out[r.task].get(k, 0) + 1
    return out


def table_rows(
    per_policy: dict[str, Any], names: list[str]
) -> tuple[list[str], list[list[str]], list[list[str]]]:
    head = ["policy"]
    for name in names:
        head += [f"{name}: {sg}" for sg in T.get(name).subgoals]
    head.append("avg score")
    rows, drows = [], []
    for pname, s in per_policy.items():
        row, drow = [pname], [pname]
        for name in names:
            for sg in T.get(name).subgoals:
                c = s["tasks"][name][sg]
                row.append(f"{c['success']}/{c['episodes']}")
                drow.append("-" if c["mean_duration_s"] is None else f"{c['mean_duration_s']:.1f}")
        row.append(f"{100 * s['avg_score']:.1f}%")
        rows.append(row)
        drows.append(drow)
    return head, rows, drows


def markdown(head: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def plot(path, per_policy: dict[str, Any], names: list[str]) -> None:
    from wbvla_cli.plotting import _plt

    plt = _plt()
    labels = [f"{n}\n{sg}" for n in names for sg in T.get(n).subgoals]
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(labels)), 3.6))
    w = 0.8 / max(len(per_policy), 1)
    for i, (pname, s) in enumerate(per_policy.items()):
        vals = [s["tasks"][n][sg]["rate"] for n in names for sg in T.get(n).subgoals]
        ax.bar(
            x + (i - (len(per_policy) - 1) / 2) * w,
            vals,
            w,
            label=f"{pname} (avg {100 * s['avg_score']:.0f}%)",
        )
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("subgoal success rate")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=110)
    plt.close(fig)


def keyframes(path, rows: list[tuple[str, np.ndarray]], per_row: int = 6) -> None:
    """One row per recorded episode: ``per_row`` evenly spaced video frames, labelled."""
    import cv2

    strips = []
    for label, frames in rows:
        idx = np.linspace(0, len(frames) - 1, per_row).round().astype(int)
        strip = np.concatenate([cv2.resize(frames[i], (280, 120)) for i in idx], axis=1)
        band = np.full((22, strip.shape[1], 3), 255, dtype=np.uint8)
        cv2.putText(band, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
        strips.append(np.concatenate([band, strip], axis=0))
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.concatenate(strips, axis=0), cv2.COLOR_RGB2BGR))
    path.write_bytes(buf.tobytes())
