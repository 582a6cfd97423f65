"""Tables (Markdown, CSV) and figures (PNG) of eval-sim results."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np

from wbvla_cli.evaluation.protocols import POSTURES, PRIMITIVES
from wbvla_cli.lmo.commands import wrap_angle

LABELS = {"forward_backward": "Fwd/Bwd", "left_right": "Lateral", "turning": "Turning", "standing": "Standing",
          "squatting": "Squatting"}  # fmt: skip


def _pm(m, s) -> str:
    return "n/a" if m is None else f"{m:.3f} ± {s:.3f}"


def table_rows(metric: str, results: dict[str, dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    if metric == "accuracy":
        head = ["policy"]
        for p in PRIMITIVES:
            head += [
                f"{LABELS[p]} pos err (m)",
                f"{LABELS[p]} yaw err (rad)",
                f"{LABELS[p]} moved",
                f"{LABELS[p]} falls",
            ]
        rows = []
        for name, cells in results.items():
            r = [name]
            for p in PRIMITIVES:
                c = cells[p]
                mv = c.get("moved_ratio")
                r += [_pm(c["pos_err_mean"], c["pos_err_std"]), _pm(c["yaw_err_mean"], c["yaw_err_std"]),
                      "n/a" if mv is None else f"{mv:.2f}", f"{c['falls']}/{c['trials']}"]  # fmt: skip
            rows.append(r)
        return head, rows
    head = ["policy"]
    for p in POSTURES:
        head += [f"{LABELS[p]} CoMS (m)", f"{LABELS[p]} height error (m)", f"{LABELS[p]} falls"]
    rows = []
    for name, cells in results.items():
        r = [name]
        for p in POSTURES:
            c = cells[p]
            he = c.get("height_err_mean")
            r += [_pm(c["coms_mean"], c["coms_std"]), "n/a" if he is None else _pm(he, c.get("height_err_std")),
                  f"{c['falls']}/{c['trials']}"]  # fmt: skip
        rows.append(r)
    return head, rows


def markdown(head: list[str], rows: list[list[str]]) -> str:
    out = "| " + " | ".join(head) + " |\n| " + " | ".join("---" for _ in head) + " |\n"
    return out + "".join("| " + " | ".join(r) + " |\n" for r in rows)


def csv_text(head: list[str], rows: list[list[str]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(head)
    w.writerows(rows)
    return buf.getvalue()


def _plt():
    from wbvla_cli.plotting import _plt as p

    return p()


def plot_accuracy(path_traj: Path, path_yaw: Path, traces: dict[str, dict[str, Any]]) -> None:
    """Top-down trajectories in each trial's start frame against the reference end pose; yaw over time."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.3))
    fig2, axes2 = plt.subplots(1, 3, figsize=(13, 3.6))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ci, (name, tr) in enumerate(traces.items()):
        col = colors[ci % len(colors)]
        c, s = np.cos(-tr["y_start"]), np.sin(-tr["y_start"])
        rel = tr["pos"] - tr["p_start"][None]
        x = c * rel[..., 0] - s * rel[..., 1]
        y = s * rel[..., 0] + c * rel[..., 1]
        refrel = tr["p_ref"] - tr["p_start"]
        rx = c * refrel[:, 0] - s * refrel[:, 1]
        ry = s * refrel[:, 0] + c * refrel[:, 1]
        dyaw = wrap_angle(tr["yaw"] - tr["y_start"][None])
        for j in range(3):
            idx = np.flatnonzero(tr["prim"] == j)
            for k, i in enumerate(idx):
                e = int(tr["fail_step"][i]) + 1  # traces end where a trial failed (red dot)
                axes[j].plot(x[:e, i], y[:e, i], "-", color=col, lw=1.2, label=name if k == 0 else None)
                axes[j].plot(rx[i], ry[i], "x", color=col, ms=8)
                axes2[j].plot(
                    tr["t"][:e], dyaw[:e, i], "-", color=col, lw=1.0, label=name if k == 0 else None
                )
                if tr["failed"][i]:
                    axes[j].plot(x[e - 1, i], y[e - 1, i], "o", color="red", ms=5)
                    axes2[j].plot(tr["t"][e - 1], dyaw[e - 1, i], "o", color="red", ms=5)
    t_act0 = None
    for tr in traces.values():
        t_act0 = (
            tr["n_warm"] * (tr["t"][1] - tr["t"][0]),
            (tr["n_warm"] + tr["n_act"]) * (tr["t"][1] - tr["t"][0]),
        )
        break
    for j, p in enumerate(PRIMITIVES):
        axes[j].set_title(f"{LABELS[p]}: path (x = reference end)", fontsize=10)
        axes[j].set_xlabel("x in start frame (m)")
        axes[j].set_ylabel("y (m)")
        axes[j].axis("equal")
        axes[j].grid(alpha=0.3)
        axes2[j].set_title(f"{LABELS[p]}: heading change", fontsize=10)
        axes2[j].set_xlabel("time (s)")
        axes2[j].set_ylabel("yaw - yaw0 (rad)")
        axes2[j].grid(alpha=0.3)
        if t_act0:
            axes2[j].axvspan(*t_act0, color="0.9")
    axes[0].legend(fontsize=8)
    axes2[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path_traj, dpi=90, format="png")
    fig2.tight_layout()
    fig2.savefig(path_yaw, dpi=90, format="png")
    plt.close(fig)
    plt.close(fig2)


def plot_coms(path: Path, traces: dict[str, dict[str, Any]]) -> None:
    """Horizontal CoM deviation from its mean, first trial of each posture, push times marked."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ci, (name, tr) in enumerate(traces.items()):
        col = colors[ci % len(colors)]
        w = tr["n_warm"]
        for j in range(len(POSTURES)):
            idx = np.flatnonzero(tr["posture"] == j)
            if not idx.size:
                continue
            i = idx[0]
            e = max(int(tr["fail_step"][i]) + 1, w + 1)  # the trace ends where the trial failed (red dot)
            c = tr["com"][w:e, i]
            dev = np.linalg.norm(c - c.mean(axis=0), axis=1)
            axes[j].plot(
                tr["t"][w:e],
                dev * 100,
                color=col,
                lw=1.0,
                label=name + (" (fell)" if tr["failed"][i] else ""),
            )
            if tr["failed"][i]:
                axes[j].plot(tr["t"][e - 1], dev[-1] * 100, "o", color="red", ms=5)
            for ev in tr["pushes"][i]:
                axes[j].axvline(ev[0], color=col, alpha=0.25, lw=0.8)
    for j, p in enumerate(POSTURES):
        axes[j].set_title(f"{LABELS[p]}: |CoM_xy - mean| (first trial; lines: pushes)", fontsize=10)
        axes[j].set_ylabel("cm")
        axes[j].grid(alpha=0.3)
        axes[j].legend(fontsize=8)
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=90, format="png")
    plt.close(fig)
