"""PNG figures (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def com_plot(
    path: str | Path,
    t: np.ndarray,
    com: np.ndarray,
    pelvis_z: np.ndarray,
    phases: list[tuple[str, float, float]],
    title: str,
) -> None:
    """CoM x/y (relative to its start) and pelvis height over time; phases shaded. com (T, 3), pelvis_z (T,)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.2), sharex=True)
    rel = com[:, :2] - com[0, :2]
    axes[0].plot(t, rel[:, 0] * 1000, label="CoM x")
    axes[0].plot(t, rel[:, 1] * 1000, label="CoM y")
    axes[0].set_ylabel("horizontal CoM (mm)")
    axes[0].legend(loc="upper right")
    axes[1].plot(t, pelvis_z, color="k", label="pelvis height")
    axes[1].plot(t, com[:, 2], color="tab:green", label="CoM height")
    axes[1].set_ylabel("height (m)")
    axes[1].set_xlabel("time (s)")
    axes[1].legend(loc="upper right")
    colors = ["#f0f0f0", "#e0ecf8"]
    for ax in axes:
        for i, (_, a, b) in enumerate(phases):
            ax.axvspan(a, b, color=colors[i % 2], zorder=0)
    for name, a, b in phases:
        axes[1].text((a + b) / 2, axes[1].get_ylim()[0], name, ha="center", va="bottom", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def contact_sheet(path: str | Path, frames: np.ndarray, cols: int = 8, title: str | None = None) -> None:
    """A grid of (N, H, W, 3) uint8 frames."""
    plt = _plt()
    n = len(frames)
    rows = max(1, int(np.ceil(n / cols)))
    fig, axes = plt.subplots(rows, cols, figsize=(cols * 1.6, rows * 1.6 + (0.4 if title else 0)))
    for i, ax in enumerate(np.atleast_1d(axes).ravel()):
        ax.axis("off")
        if i < n:
            ax.imshow(frames[i])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100, format="png")
    plt.close(fig)


def training_curves(path: str | Path, rows: list[dict]) -> None:
    """RL training curves from metrics.jsonl rows (one per PPO iteration), stage boundaries marked."""
    plt = _plt()
    panels = (
        ("mean_reward", "mean episode return"),
        ("mean_episode_s", "mean episode length (s)"),
        ("fall_rate", "fall rate of ended episodes"),
        (("progress_x", "progress_y", "progress_yaw"), "speed along the command / reference"),
        ("still_speed", "base speed when told to stand (m/s)"),
        ("action_std", "policy action std"),
    )
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    x = np.array([r["step"] for r in rows])
    stages = np.array([r.get("stage", 1) for r in rows])
    for ax, (keys, title) in zip(axes.ravel(), panels, strict=True):
        for k in (keys,) if isinstance(keys, str) else keys:
            ys = np.array([r.get(k) if r.get(k) is not None else np.nan for r in rows], dtype=float)
            if np.isfinite(ys).any():
                ax.plot(x, ys, label=k if not isinstance(keys, str) else None, lw=1.2)
        for i in np.flatnonzero(np.diff(stages) != 0):
            ax.axvline(x[i + 1], color="k", ls="--", lw=0.8)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("PPO iteration")
        ax.grid(alpha=0.3)
        if not isinstance(keys, str) and ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90, format="png")
    plt.close(fig)


def loss_and_val_curves(run, title: str, train_keys: list[str], val_keys: list[str],
                        ylabels: tuple[str, str] = ("", ""), label=lambda k: k) -> None:  # fmt: skip
    """Two panels into the run's ``curves.png``: training scalars per logged step, held-out scalars per
    evaluation. Keys a row lacks are skipped; nothing is written before the first logged step."""
    ms = run.read_metrics()
    if not any(k in m for m in ms for k in train_keys):
        return
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.6))
    for i, (keys, style) in enumerate(((train_keys, "-"), (val_keys, "o-"))):
        for key in keys:
            pts = [(m["step"], m[key]) for m in ms if key in m]
            if pts:
                ax[i].plot(*zip(*pts, strict=True), style, label=label(key))
        ax[i].set_xlabel("step")
        ax[i].set_ylabel(ylabels[i])
        if ax[i].get_legend_handles_labels()[0]:
            ax[i].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    with run.artifact("curves.png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
