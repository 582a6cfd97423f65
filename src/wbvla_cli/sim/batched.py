"""The batched simulator: N environments of one scene stepped together in C on several threads.

Built on ``mujoco.batch.Batch`` (MuJoCo >= 4): each call loads every simulation's state row into an
MjData, runs ``mj_step`` ``decimation`` times with the PD targets held (PD runs inside the physics as
position actuators), computes position and velocity quantities at the new state, and saves the row
back, on ``threads`` threads including the caller's. No Python runs inside the substeps, and results
are bit-identical to stepping one MjData per environment.

Shapes: N = num_envs, J = number of actuated joints (``robot.actuated_joints`` order).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import mujoco.batch
import numpy as np

from wbvla_cli.arrays import namespace
from wbvla_cli.errors import ConfigError
from wbvla_cli.sim.delay import DelayLine
from wbvla_cli.sim.scene import Scene

IdsLike = Sequence[int] | np.ndarray | None


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(N, 4) wxyz unit quaternions -> (N, 3, 3) rotation matrices (numpy arrays or tensors)."""
    xp = np if isinstance(q, np.ndarray) else namespace(q)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return xp.stack(
        [
            xp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            xp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            xp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def yaw_of(q: np.ndarray) -> np.ndarray:
    """(N, 4) wxyz -> (N,) heading angle about world z."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class SimReads:
    """What every backend reads the same way from its state arrays: ``_qpos`` (N, nq), ``_qvel`` (N, nv),
    ``_xpos`` (N, nbody, 3), ``_xmat`` (N, nbody, 9), ``_subtree_com`` (N, nbody, 3), ``_sensordata`` (N, ns),
    ``_actuator_force`` (N, nu); and ``scene``, ``model``, ``num_envs``, ``nj``, ``decimation``."""

    scene: Scene
    num_envs: int
    nj: int
    all_ids: np.ndarray
    _qpos: np.ndarray
    _qvel: np.ndarray
    _xpos: np.ndarray
    _xmat: np.ndarray
    _subtree_com: np.ndarray
    _sensordata: np.ndarray
    _actuator_force: np.ndarray
    model: mujoco.MjModel
    decimation: int
    _stand: np.ndarray | None

    def raw(self, field: str) -> np.ndarray:
        """The state array ``field`` (qpos, qvel, xpos, xmat, sensordata, actuator_force) of every env."""
        return getattr(self, "_" + field)

    @property
    def physics_dt(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def control_dt(self) -> float:
        return self.physics_dt * self.decimation

    @property
    def max_action_lag(self) -> int:
        """Largest per-env action lag (physics steps) the model's actuator history supports."""
        n = int(self.model.actuator_history[0, 0]) if self.model.nu else 0
        return max(n - 2, 0)

    def history_value_slots(self) -> tuple[np.ndarray, np.ndarray]:
        """Columns of the actuator history buffer that hold past commands, and the joint each belongs to
        (MuJoCo's layout per actuator: 2 header slots, n times, n values)."""
        cols: list[int] = []
        act: list[int] = []
        for a in range(self.nj):
            n = int(self.model.actuator_history[a, 0])
            adr = int(self.model.actuator_historyadr[a]) + 2 + n
            cols.extend(range(adr, adr + n))
            act.extend([a] * n)
        return np.asarray(cols, dtype=np.int64), np.asarray(act, dtype=np.int64)

    def standing_qpos(self) -> np.ndarray:
        if self._stand is None:
            from wbvla_cli.robots.posture import standing_qpos

            self._stand = standing_qpos(self.scene)
        return self._stand

    def _ids(self, env_ids: IdsLike) -> np.ndarray:
        if env_ids is None:
            return self.all_ids
        ids = np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_envs):
            raise IndexError(f"env ids must lie in [0, {self.num_envs})")
        return ids

    @property
    def base_pos(self) -> np.ndarray:
        b = self.scene.base_qpos_adr
        return self._qpos[:, b : b + 3].copy()

    @property
    def base_quat(self) -> np.ndarray:
        b = self.scene.base_qpos_adr
        return self._qpos[:, b + 3 : b + 7].copy()

    @property
    def base_rot(self) -> np.ndarray:
        return quat_to_mat(self.base_quat)

    @property
    def base_yaw(self) -> np.ndarray:
        return yaw_of(self.base_quat)

    @property
    def base_lin_vel_world(self) -> np.ndarray:
        d = self.scene.base_dof_adr
        return self._qvel[:, d : d + 3].copy()

    @property
    def base_lin_vel(self) -> np.ndarray:
        """Base linear velocity in the base frame (N, 3)."""
        return np.einsum("nji,nj->ni", self.base_rot, self.base_lin_vel_world)

    @property
    def base_ang_vel(self) -> np.ndarray:
        """Base angular velocity in the base frame (N, 3) (MuJoCo's free-joint convention)."""
        d = self.scene.base_dof_adr
        return self._qvel[:, d + 3 : d + 6].copy()

    @property
    def projected_gravity(self) -> np.ndarray:
        """Unit gravity direction in the base frame (N, 3); (0, 0, -1) when upright."""
        return -self.base_rot[:, 2, :]

    @property
    def joint_pos(self) -> np.ndarray:
        return self._qpos[:, self.scene.qpos_adr]

    @property
    def joint_vel(self) -> np.ndarray:
        return self._qvel[:, self.scene.dof_adr]

    @property
    def actuator_force(self) -> np.ndarray:
        """Actuator torques (N, J) of the last substep, in actuated-joint order."""
        return self._actuator_force[:, : self.nj].copy()

    def body_rot(self, body_ids: np.ndarray) -> np.ndarray:
        """World rotation matrices (N, len(body_ids), 3, 3)."""
        return self._xmat[:, body_ids].reshape(self.num_envs, len(body_ids), 3, 3)

    @property
    def com(self) -> np.ndarray:
        """Whole-robot centre of mass (N, 3), world frame."""
        return self._subtree_com[:, self.scene.pelvis_id].copy()

    def body_pos(self, body_id: int) -> np.ndarray:
        return self._xpos[:, body_id].copy()

    @property
    def torso_pos(self) -> np.ndarray:
        return self.body_pos(self.scene.torso_id)

    @property
    def foot_pos(self) -> np.ndarray:
        return self._xpos[:, self.scene.foot_ids].copy()

    @property
    def foot_force(self) -> np.ndarray:
        """Net contact force on each foot (N, 2, 3), world frame, one physics substep behind."""
        a = self.scene.foot_sensor_adr
        # the sensor reports the force the foot exerts; negate for the ground reaction on the foot
        return -np.stack([self._sensordata[:, i + 1 : i + 4] for i in a], axis=1)

    @property
    def foot_contact(self) -> np.ndarray:
        """(N, 2) bool: the foot touches anything."""
        a = self.scene.foot_sensor_adr
        return np.stack([self._sensordata[:, i] > 0 for i in a], axis=1)

    # ------------------------------------------------------------ disturbance
    def set_body_wrench(
        self, body_id: int, force: np.ndarray, torque: np.ndarray | None = None, env_ids: IdsLike = None
    ) -> None:
        raise NotImplementedError

    def set_torso_wrench(
        self, force: np.ndarray, torque: np.ndarray | None = None, env_ids: IdsLike = None
    ) -> None:
        self.set_body_wrench(self.scene.torso_id, force, torque, env_ids)


class BatchedSim(SimReads):
    """N environments of ``scene``; control at ``1 / (timestep * decimation)`` Hz."""

    backend = "mujoco"

    def __init__(
        self,
        scene: Scene,
        num_envs: int,
        threads: int = 1,
        decimation: int = 4,
        max_action_delay: int = 0,
        persistent: bool = False,
    ):
        if int(num_envs) < 1:
            raise ConfigError(f"num_envs must be >= 1 (got {num_envs})")
        if int(threads) < 1:
            raise ConfigError(f"threads must be >= 1 (got {threads})")
        if int(decimation) < 1:
            raise ConfigError(f"decimation must be >= 1 (got {decimation})")
        self.scene = scene
        self.model = scene.model
        self.num_envs = int(num_envs)
        self.decimation = int(decimation)
        self.threads = int(threads)
        # Not persistent by default: each thread steps the state rows through its own MjData, which stays in
        # cache. One MjData per env (persistent=True) measured about 20 % slower at 256 envs under MuJoCo 4.1,
        # whose faster mj_step leaves memory traffic the larger share (benchmarks/sim_throughput.py reports
        # both, docs/simulation.md); the results are identical, since a row holds the whole integration state.
        self.batch = mujoco.batch.Batch(
            self.model, nsim=self.num_envs, nthread=self.threads, persistent=bool(persistent)
        )
        b = self.batch
        self._qpos = b.bind("qpos")
        self._qvel = b.bind("qvel")
        self._ctrl = b.bind("ctrl")
        self._xfrc = b.bind("xfrc_applied")
        self._time = b.bind("time")
        self._subtree_com = b.bind("subtree_com")
        self._xpos = b.bind("xpos")
        self._xquat = b.bind("xquat")
        self._sensordata = b.bind("sensordata")
        self._qfrc_applied = b.bind("qfrc_applied")
        self._actuator_force = b.bind("actuator_force")
        self._xmat = b.bind("xmat")
        self.nj = scene.num_joints
        self.all_ids = np.arange(self.num_envs)
        # randomisation hooks used by step(): joint-target offset (N, J), action delay (control steps)
        self.actuation_offset = np.zeros((self.num_envs, self.nj))
        self.action_delay = DelayLine(self.num_envs, self.nj, max_action_delay)
        self.default_targets = scene.robot.default_vector()
        self._stand: np.ndarray | None = None
        self._delay: np.ndarray | None = None
        self._history = b.bind("history") if self.model.nhistory else None
        # envs MuJoCo raised in, or reset itself after a divergence, since the caller last cleared this
        self.failed = np.zeros(self.num_envs, dtype=bool)
        self.reset()

    # ----------------------------------------------------------------- timing
    @property
    def time(self) -> np.ndarray:
        return self._time.reshape(self.num_envs).copy()

    # ------------------------------------------------------------------ reset
    def reset(
        self, env_ids: IdsLike = None, qpos: np.ndarray | None = None, qvel: np.ndarray | None = None
    ) -> None:
        """Reset envs to the model defaults, then to ``qpos`` (n, nq) or the standing pose, and ``qvel``."""
        ids = self._ids(env_ids)
        if ids.size == 0:
            return
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        q = self.standing_qpos() if qpos is None else qpos
        self._qpos[ids] = q
        self._qvel[ids] = 0.0 if qvel is None else qvel
        self._xfrc[ids] = 0.0
        self._qfrc_applied[ids] = 0.0
        self._ctrl[ids] = self.joint_pos[ids] if qpos is not None else self.default_targets
        self.action_delay.reset(ids, self._ctrl[ids])
        self._fill_action_history(ids)
        self.batch.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)

    # ------------------------------------------------------------------- step
    def step(self, joint_targets: np.ndarray, env_ids: IdsLike = None) -> None:
        """Hold PD targets ``joint_targets`` (N, J) for ``decimation`` physics steps.

        The actuation offset is added and the action delay applied before the targets reach the
        actuators. With ``env_ids`` only those envs are stepped and ``joint_targets`` is (n, J).
        """
        targets = np.asarray(joint_targets, dtype=np.float64)
        if env_ids is None:
            if targets.shape != (self.num_envs, self.nj):
                raise ValueError(f"joint_targets must be ({self.num_envs}, {self.nj}), got {targets.shape}")
            if self.action_delay.max_delay > 0:
                self.action_delay.push(targets)
                targets = self.action_delay.get()
            self._ctrl[:] = targets + self.actuation_offset
            t_before = self._time.reshape(self.num_envs).copy()
            try:
                self.batch.step(None, nstep=self.decimation, stage=mujoco.mjtStage.mjSTAGE_VEL)
            except mujoco.batch.SimulationError as e:  # those envs kept their state; the caller resets them
                self.failed[e.ids] = True
            # MuJoCo resets a diverged simulation (bad qpos/qvel/qacc) to qpos0 with a warning: time goes back
            self.failed |= self._time.reshape(self.num_envs) < t_before + 0.5 * self.control_dt
            return
        ids = self._ids(env_ids)
        self._ctrl[ids] = targets + self.actuation_offset[ids]
        self.batch.step(ids, nstep=self.decimation, stage=mujoco.mjtStage.mjSTAGE_VEL)

    def set_action_lag(self, lag_steps: np.ndarray, env_ids: IdsLike = None) -> None:
        """Delay every actuator command of the envs by ``lag_steps`` (n,) physics steps, in C.

        Uses MuJoCo's native actuator delay (the scene must be built with ``SceneSpec.action_history``):
        the command applied at physics time t is the one set at t - lag * timestep (zero-order hold).
        """
        ids = self._ids(env_ids)
        lag = np.asarray(lag_steps, dtype=np.int64).reshape(-1)
        if lag.size and (lag.min() < 0 or lag.max() > self.max_action_lag):
            raise ValueError(f"action lag must lie in [0, {self.max_action_lag}] physics steps")
        if self._delay is None:
            self._delay = self.batch.expand("actuator_delay")
        self._delay[ids] = (lag * self.physics_dt)[:, None]

    def _fill_action_history(self, ids: np.ndarray) -> None:
        """After a reset: the actuators' command history holds the current targets, not zeros."""
        if self._history is None or self.model.nu == 0:
            return
        cols, act = self.history_value_slots()
        self._history[np.ix_(ids, cols)] = self._ctrl[ids][:, act]

    def set_joint_torque(self, tau: np.ndarray, env_ids: IdsLike = None) -> None:
        """Add generalized forces (n, J) on the actuated joints (held until changed; cleared by reset)."""
        ids = self._ids(env_ids)
        self._qfrc_applied[np.ix_(ids, self.scene.dof_adr)] = tau

    # ------------------------------------------------------------------ state
    def get_state(self, env_ids: IdsLike = None) -> np.ndarray:
        """(n, nstate) copies of the envs' full integration state rows (qpos, qvel, ctrl, warmstart, ...)."""
        return self.batch.state[self._ids(env_ids)].copy()

    def set_state(self, states: np.ndarray, env_ids: IdsLike = None) -> None:
        ids = self._ids(env_ids)
        self.batch.state[ids] = states
        self.batch.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)

    # ------------------------------------------------------------------ reads
    def tensor(self, field: str):
        """A state field of every env as a CPU torch tensor sharing the simulator's memory (as WarpSim's).
        MuJoCo binds derived fields (xpos, sensordata, ...) read-only; their tensors are for reading."""
        import warnings

        import torch

        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
            return torch.from_numpy(self.raw(field))

    @property
    def failed_t(self):
        """``failed`` as a CPU torch tensor on the same memory."""
        import torch

        return torch.from_numpy(self.failed)

    @property
    def qpos(self) -> np.ndarray:
        return self._qpos

    @property
    def qvel(self) -> np.ndarray:
        return self._qvel

    # ------------------------------------------------------------ disturbance
    def set_body_wrench(
        self, body_id: int, force: np.ndarray, torque: np.ndarray | None = None, env_ids: IdsLike = None
    ) -> None:
        """Apply a world-frame force (n, 3) and torque (n, 3) at a body's CoM until changed."""
        ids = self._ids(env_ids)
        self._xfrc[ids, body_id, 0:3] = force
        self._xfrc[ids, body_id, 3:6] = 0.0 if torque is None else torque

    def clear_wrenches(self, env_ids: IdsLike = None) -> None:
        self._xfrc[self._ids(env_ids)] = 0.0

    def kick_base(self, dv: np.ndarray, env_ids: IdsLike = None) -> None:
        """Add ``dv`` (n, 3) to the base's world linear velocity; velocity-dependent quantities follow."""
        ids = self._ids(env_ids)
        d = self.scene.base_dof_adr
        self._qvel[ids, d : d + 3] += dv
        self.batch.forward(ids, stage=mujoco.mjtStage.mjSTAGE_VEL)

    # ---------------------------------------------------- randomisation hooks
    def expand(self, field: str) -> np.ndarray:
        """Per-env (N, ...) view of a model field (see mujoco.batch.Batch.expand)."""
        return self.batch.expand(field)

    def set_const(self, env_ids: IdsLike = None) -> None:
        self.batch.set_const(self._ids(env_ids))

    def env_data(self, env: int, data: mujoco.MjData | None = None) -> mujoco.MjData:
        """A full MjData of one env (for rendering or any mj_ function), its derived fields computed."""
        d = self.batch.get_data(int(env), data)
        mujoco.mj_forward(self.env_model(env), d)
        return d

    def env_model(self, env: int) -> mujoco.MjModel:
        return self.batch.get_model(int(env))
