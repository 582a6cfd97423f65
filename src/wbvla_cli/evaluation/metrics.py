"""Metric maths of the simulation protocols, as pure functions (paper App. B.4).

Locomotion accuracy: the reference pose integrates the commanded body-frame velocity during the active phase
only; errors are averaged over the settling phase against the reference's final pose.
CoM sway: RMS deviation of the horizontal CoM projection from its temporal mean,
``sqrt(1/T int ||c(t) - c_bar||^2 dt)``.
"""

from __future__ import annotations

import numpy as np

from wbvla_cli.lmo.commands import wrap_angle


def integrate_reference(
    p0: np.ndarray, yaw0: np.ndarray, cmd: np.ndarray, dt: float, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Final reference pose after ``steps`` of constant body-frame command ``cmd`` (n, 3) = (v_x, v_y, w_z).

    p0 (n, 2), yaw0 (n,). Forward Euler at ``dt`` with the heading advanced after each position update.
    """
    p = np.array(p0, dtype=np.float64, copy=True)
    yaw = np.array(yaw0, dtype=np.float64, copy=True)
    for _ in range(int(steps)):
        c, s = np.cos(yaw), np.sin(yaw)
        p[:, 0] += (c * cmd[:, 0] - s * cmd[:, 1]) * dt
        p[:, 1] += (s * cmd[:, 0] + c * cmd[:, 1]) * dt
        yaw += cmd[:, 2] * dt
    return p, yaw


def settling_errors(
    pos: np.ndarray, yaw: np.ndarray, p_ref: np.ndarray, yaw_ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean position error (m) and mean |yaw error| (rad) over the settling phase, per trial.

    pos (T, n, 2) and yaw (T, n) over the settling phase; p_ref (n, 2), yaw_ref (n,).
    """
    pe = np.linalg.norm(pos - p_ref[None], axis=2).mean(axis=0)
    ye = np.abs(wrap_angle(yaw - yaw_ref[None])).mean(axis=0)
    return pe, ye


def commanded_progress(
    pos_end: np.ndarray,
    yaw_end: np.ndarray,
    p0: np.ndarray,
    yaw0: np.ndarray,
    cmd: np.ndarray,
    active_s: float,
) -> np.ndarray:
    """How much of the commanded motion happened during the active phase, per trial (1 = all, 0 = none).

    Translation: displacement along the commanded direction (start frame) over |v| * active_s; turning: the
    heading change along the commanded sense over |w| * active_s. It tells walking from standing still.
    """
    c, s = np.cos(yaw0), np.sin(yaw0)
    d = pos_end - p0
    fwd = c * d[:, 0] + s * d[:, 1]
    lat = -s * d[:, 0] + c * d[:, 1]
    turn = wrap_angle(yaw_end - yaw0)
    out = np.zeros(len(cmd))
    for k, moved in enumerate((fwd, lat, turn)):
        on = cmd[:, k] != 0
        out[on] = moved[on] * np.sign(cmd[on, k]) / (np.abs(cmd[on, k]) * active_s)
    return out


def com_sway(com_xy: np.ndarray) -> np.ndarray:
    """CoM sway (m) per trial from horizontal CoM samples (T, n, 2) at a uniform rate."""
    dev = com_xy - com_xy.mean(axis=0, keepdims=True)
    return np.sqrt(np.mean(np.sum(dev**2, axis=2), axis=0))


def mean_std(x: np.ndarray) -> tuple[float | None, float | None]:
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return None, None
    return float(x.mean()), float(x.std())
