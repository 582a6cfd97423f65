"""Offscreen rendering of the head camera (and a third-person view) with MuJoCo's renderer.

Set ``MUJOCO_GL=egl`` (the CLI does when unset): software EGL renders primitive scenes at hundreds
of frames per second on a CPU as long as shadows are off (see docs/benchmarks.md).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from wbvla_cli.errors import WbvlaError  # noqa: E402


class CameraRenderer:
    """Renders ``camera`` (a name, an id, or -1 for a free tracking view) into (H, W, 3) uint8 arrays."""

    def __init__(
        self, model: mujoco.MjModel, width: int = 128, height: int = 128, camera: str | int = "head_camera"
    ):
        try:
            self.renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as e:
            raise WbvlaError(
                f"offscreen rendering is unavailable (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {e}"
            ) from None
        self.model = model
        self.camera = camera
        self.width, self.height = width, height
        self._free = None
        if camera == -1:
            self._free = mujoco.MjvCamera()
            self._free.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            self._free.trackbodyid = 1
            self._free.distance = 3.0
            self._free.elevation = -15.0
            self._free.azimuth = 135.0

    def render(self, data: mujoco.MjData) -> np.ndarray:
        cam = self._free if self._free is not None else self.camera
        self.renderer.update_scene(data, camera=cam)
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> CameraRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def render_trajectory(
    model: mujoco.MjModel, qpos: np.ndarray, width: int, height: int, camera: str | int, progress=None
) -> np.ndarray:
    """Render frames (T, H, W, 3) of a recorded qpos trajectory (T, nq) by kinematics alone."""
    data = mujoco.MjData(model)
    frames = np.empty((len(qpos), height, width, 3), dtype=np.uint8)
    with CameraRenderer(model, width, height, camera) as r:
        for t, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            frames[t] = r.render(data)
            if progress is not None:
                progress(1)
    return frames
