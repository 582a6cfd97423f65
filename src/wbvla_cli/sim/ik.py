"""Differential inverse kinematics on MuJoCo's site Jacobians (damped least squares with a posture bias).

Used by the synthetic manipulation generator to move the arms to grasp sites; kinematic only
(``mj_kinematics`` and ``mj_comPos`` are enough for ``mj_jacSite``), no physics is stepped.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np


class SiteIK:
    """Position IK of one site over a set of joints (hinge or slide)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        site: str,
        joints: Sequence[str],
        damping: float = 0.05,
        posture_gain: float = 0.05,
        max_step: float = 0.15,
    ):
        self.model = model
        self.site = model.site(site).id
        ids = [model.joint(j).id for j in joints]
        self.qadr = np.array([model.jnt_qposadr[j] for j in ids])
        self.dadr = np.array([model.jnt_dofadr[j] for j in ids])
        lim = model.jnt_limited[ids].astype(bool)
        rng = model.jnt_range[ids]
        self.lo = np.where(lim, rng[:, 0], -np.inf)
        self.hi = np.where(lim, rng[:, 1], np.inf)
        self.damping = damping
        self.posture_gain = posture_gain
        self.max_step = max_step
        self._jacp = np.zeros((3, model.nv))

    def solve(
        self, data: mujoco.MjData, target: np.ndarray, nominal: np.ndarray | None = None, iters: int = 4
    ) -> float:
        """Move the joints in ``data.qpos`` toward placing the site at ``target``; returns the error (m)."""
        m = self.model
        for _ in range(iters):
            mujoco.mj_kinematics(m, data)
            mujoco.mj_comPos(m, data)
            e = np.asarray(target) - data.site_xpos[self.site]
            mujoco.mj_jacSite(m, data, self._jacp, None, self.site)
            J = self._jacp[:, self.dadr]
            JJt = J @ J.T + (self.damping**2) * np.eye(3)
            dq = J.T @ np.linalg.solve(JJt, e)
            if nominal is not None and self.posture_gain > 0:
                # null-space pull toward a nominal posture keeps the elbow natural
                N = np.eye(len(self.dadr)) - J.T @ np.linalg.solve(JJt, J)
                dq = dq + N @ (self.posture_gain * (nominal - data.qpos[self.qadr]))
            n = np.abs(dq).max()
            if n > self.max_step:
                dq *= self.max_step / n
            data.qpos[self.qadr] = np.clip(data.qpos[self.qadr] + dq, self.lo, self.hi)
        mujoco.mj_kinematics(m, data)
        return float(np.linalg.norm(np.asarray(target) - data.site_xpos[self.site]))
