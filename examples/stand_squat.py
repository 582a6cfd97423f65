"""Library example: build a scene, stand and squat the default robot in 8 parallel envs, grab a frame.

    python examples/stand_squat.py            # prints pelvis heights, writes stand_squat_frame.png

The same stage through the CLI (with a run directory, MP4 and CoM plot): ``wbvla sim --robot x2``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from wbvla_cli import robots  # noqa: E402
from wbvla_cli.robots.posture import compensated_targets, squat_pose  # noqa: E402
from wbvla_cli.sim.batched import BatchedSim  # noqa: E402
from wbvla_cli.sim.render import CameraRenderer  # noqa: E402
from wbvla_cli.sim.scene import Prop, SceneSpec, build_scene  # noqa: E402


def main() -> None:
    spec = robots.get("x2")
    scene = build_scene(
        spec, SceneSpec(props=(Prop("table", pos=(1.0, 0.0)), Prop("paper_bag", pos=(0.9, 0.1), z=0.75)))
    )
    sim = BatchedSim(scene, num_envs=8, threads=2)  # 50 Hz control over 200 Hz physics
    stand = compensated_targets(scene, spec.default_vector())
    squat = compensated_targets(scene, squat_pose(scene, drop=0.22))
    for k in range(200):  # 4 s: stand 1 s, squat over 2 s, hold 1 s
        a = float(np.clip((k - 50) / 100, 0, 1))
        sim.step(np.broadcast_to((1 - a) * stand + a * squat, (sim.num_envs, sim.nj)))
    print("pelvis heights (m):", np.round(sim.base_pos[:, 2], 3))
    print("CoM (m):", np.round(sim.com[0], 3), " foot forces z (N):", np.round(sim.foot_force[0, :, 2], 1))
    with CameraRenderer(scene.model, 224, 224, spec.head_camera.name) as cam:
        frame = cam.render(sim.env_data(0))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave("stand_squat_frame.png", frame)
    print("wrote stand_squat_frame.png")


if __name__ == "__main__":
    main()
