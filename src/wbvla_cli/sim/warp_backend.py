"""The batched simulator on MuJoCo Warp: N worlds of one scene stepped together by Warp kernels (GPU, or the
CPU device for tests), behind the interface of :class:`~wbvla_cli.sim.batched.BatchedSim`.

State lives in Warp arrays on the device; :meth:`WarpSim.tensor` gives any field as a torch tensor sharing that
memory (``wp.to_torch``, no copy), and the numpy reads of the shared interface (``base_pos``, ``com``, ...) are
views on the CPU device and copies on a GPU. Writes (reset, targets, wrenches, torques) go through the torch
views, so they land on the device either way.

MuJoCo's native actuator delay (``set_action_lag``, the scene's ``action_history``) is MuJoCo Warp's own, per
world. The randomisation hooks are per-world model arrays: the fields in ``RANDOMISABLE`` (and the constants
derived from them) get a leading world dimension at ``put_model``; ``expand`` hands out their host values and
``set_const`` sends them to the device and recomputes the derived constants there (``mujoco_warp.set_const``).
Any other field is refused in one line. Install with ``pip install 'wbvla[warp]'``.
"""

from __future__ import annotations

import numpy as np

from wbvla_cli.arrays import Arrays
from wbvla_cli.errors import ConfigError
from wbvla_cli.sim.batched import IdsLike, SimReads
from wbvla_cli.sim.delay import DelayLine
from wbvla_cli.sim.scene import Scene

FIELDS = ("qpos", "qvel", "ctrl", "act", "qacc_warmstart", "xfrc_applied", "qfrc_applied", "time", "subtree_com",
          "xpos", "xquat", "xmat", "sensordata", "actuator_force")  # fmt: skip
# model fields the randomisation hooks (sim/randomization.py) write per world, and the constants set_const
# derives from them (mass and inertia feed subtree masses, inverse weights and actuator accelerations)
RANDOMISABLE = ("body_mass", "body_inertia", "body_ipos", "geom_friction", "geom_solref", "actuator_gainprm",
                "actuator_biasprm")  # fmt: skip
DERIVED = ("body_subtreemass", "body_invweight0", "dof_invweight0", "actuator_acc0")


def _import():
    try:
        import warp as wp

        wp.config.log_level = wp.LOG_ERROR  # no banner or compile log on stdout (--json), no CUDA notice
        import mujoco_warp as mjw
    except ImportError:
        raise ConfigError(
            "--backend warp needs MuJoCo Warp: pip install 'wbvla[warp]' (mujoco-warp, warp-lang)"
        ) from None
    return wp, mjw


def require_warp() -> None:
    """Raise the one-line install hint unless MuJoCo Warp imports."""
    _import()


def warp_available() -> bool:
    try:
        _import()
    except ConfigError:
        return False
    return True


class WarpSim(SimReads):
    """N worlds of ``scene`` in MuJoCo Warp; control at ``1 / (timestep * decimation)`` Hz.

    ``nconmax`` / ``njmax``: contact and constraint buffers per world (sized by hand in MuJoCo Warp; the
    defaults cover a humanoid standing or walking on a plane, with margin)."""

    backend = "warp"

    def __init__(self, scene: Scene, num_envs: int, decimation: int = 4, device: str = "auto",
                 max_action_delay: int = 0, nconmax: int = 48, njmax: int = 256):  # fmt: skip
        import mujoco
        import torch

        if int(num_envs) < 1:
            raise ConfigError(f"num_envs must be >= 1 (got {num_envs})")
        if int(decimation) < 1:
            raise ConfigError(f"decimation must be >= 1 (got {decimation})")
        wp, mjw = _import()
        self.wp, self.mjw, self.torch = wp, mjw, torch
        if device == "auto":
            device = "cuda" if wp.is_cuda_available() else "cpu"
        if not (device in ("cpu", "cuda") or (device.startswith("cuda:") and device[5:].isdigit())):
            raise ConfigError(f"warp device must be cpu, cuda, cuda:N or auto (got {device!r})")
        self.device = device
        self.scene = scene
        self.model = scene.model
        self.num_envs = int(num_envs)
        self.decimation = int(decimation)
        self.nj = scene.num_joints
        self.all_ids = np.arange(self.num_envs)
        self.default_targets = scene.robot.default_vector()
        # the randomisation hooks write the actuation offset on the host; set_const sends it to the device
        self.actuation_offset = np.zeros((self.num_envs, self.nj))
        self._stand: np.ndarray | None = None
        d0 = mujoco.MjData(self.model)
        d0.qpos[:] = self.standing_qpos()
        mujoco.mj_forward(self.model, d0)
        with wp.ScopedDevice(device):
            batched = RANDOMISABLE + DERIVED + (("actuator_delay",) if self.model.nhistory else ())
            self.mw = mjw.put_model(self.model, batch_sizes=dict.fromkeys(batched, self.num_envs))
            # the scene caps the line search at ls_iterations (10), as the C backend does silently; Warp would
            # print a warning on stdout (into --json) each time the cap is met. Buffer overflows still warn.
            self.mw.opt.warn_overflow &= ~mjw.OverflowType.LS_ITERATIONS
            self.dw = mjw.put_data(self.model, d0, nworld=self.num_envs, nconmax=nconmax, njmax=njmax)
        fields = FIELDS + (("history",) if self.model.nhistory else ())
        self.t = {k: wp.to_torch(getattr(self.dw, k)) for k in fields}
        dev = self.t["qpos"].device
        self.arrays = Arrays.torch(str(dev), dtype=self.t["ctrl"].dtype)  # for the delay line (no draws)
        self.action_delay = DelayLine(self.num_envs, self.nj, max_action_delay, self.arrays)  # control steps
        self._offset_t = torch.zeros((self.num_envs, self.nj), dtype=self.t["ctrl"].dtype, device=dev)
        self.failed_t = torch.zeros(self.num_envs, dtype=torch.bool, device=dev)  # see ``failed``
        self._default_t = torch.as_tensor(self.default_targets, dtype=self.t["ctrl"].dtype, device=dev)
        self._qpos_adr = torch.as_tensor(np.asarray(self.scene.qpos_adr), device=dev)
        self._dof_adr = torch.as_tensor(np.asarray(self.scene.dof_adr), device=dev)
        self._row0 = {k: self.t[k][0].clone() for k in ("qpos", "qvel", "act", "qacc_warmstart")}
        if self.model.nhistory:
            self._row0["history"] = self.t["history"][0].clone()  # the history of a freshly reset MjData
            cols, act = self.history_value_slots()
            self._hist_cols = torch.as_tensor(cols, device=self.t["history"].device)
            self._hist_act = torch.as_tensor(act, device=self.t["history"].device)
        self._host: dict[str, np.ndarray] = {}  # expand()'s host values of per-world model fields
        self.reset()

    # ----------------------------------------------------------------- device views
    def tensor(self, field: str):
        """A field of every world as a torch tensor on the device (shared memory: writes reach the simulation)."""
        if field not in self.t:
            self.t[field] = self.wp.to_torch(getattr(self.dw, field))
        return self.t[field]

    def _np(self, field: str) -> np.ndarray:
        return getattr(self.dw, field).numpy()  # a view on the CPU device, a copy from a GPU

    def _rows(self, env_ids):
        """World indices (None: all; a numpy array, a list or a tensor) as a long tensor on the device."""
        if env_ids is None:
            return self.torch.arange(self.num_envs, device=self.failed_t.device)
        if isinstance(env_ids, self.torch.Tensor):
            return env_ids.to(device=self.failed_t.device, dtype=self.torch.long)
        return self.torch.as_tensor(np.asarray(env_ids, dtype=np.int64), device=self.failed_t.device)

    def _val(self, value, like):
        """``value`` (numpy, a scalar or a tensor) as a tensor of ``like``'s dtype on its device."""
        if isinstance(value, np.ndarray):
            value = np.ascontiguousarray(value)
        return self.torch.as_tensor(value, dtype=like.dtype, device=like.device)

    def _put(self, field: str, rows, value) -> None:
        t = self.t[field]
        t[rows] = self._val(value, t)

    @property
    def failed(self) -> np.ndarray:
        """(N,) bool on the host (a copy): worlds whose state went non-finite since the last reset; the device
        flags are ``failed_t``."""
        return self.failed_t.cpu().numpy()

    # the reads of SimReads
    _qpos = property(lambda self: self._np("qpos"))
    _qvel = property(lambda self: self._np("qvel"))
    _xpos = property(lambda self: self._np("xpos"))
    _xmat = property(lambda self: self._np("xmat").reshape(self.num_envs, -1, 9))
    _subtree_com = property(lambda self: self._np("subtree_com"))
    _sensordata = property(lambda self: self._np("sensordata"))
    _actuator_force = property(lambda self: self._np("actuator_force"))

    @property
    def time(self) -> np.ndarray:
        return self._np("time").reshape(self.num_envs).astype(np.float64)

    @property
    def qpos(self) -> np.ndarray:
        return self._qpos.astype(np.float64)

    @property
    def qvel(self) -> np.ndarray:
        return self._qvel.astype(np.float64)

    # ------------------------------------------------------------------ reset
    def reset(
        self, env_ids: IdsLike = None, qpos: np.ndarray | None = None, qvel: np.ndarray | None = None
    ) -> None:
        """Reset worlds to the standing pose (or ``qpos`` (n, nq)) at rest (or ``qvel``), targets at the pose."""
        rows = self._rows(env_ids)
        n = len(rows)
        if n == 0:
            return
        tq = self.t["qpos"]
        q = self._val(self.standing_qpos() if qpos is None else qpos, tq).expand(n, self.model.nq)
        self._put("qpos", rows, q)
        self._put("qvel", rows, 0.0 if qvel is None else qvel)
        for field in ("act", "qacc_warmstart", "xfrc_applied", "qfrc_applied", "time"):
            self._put(field, rows, 0.0)
        ctrl = q[:, self._qpos_adr] if qpos is not None else self._default_t.expand(n, self.nj)
        full = self.torch.zeros((n, self.model.nu), dtype=tq.dtype, device=tq.device)
        full[:, : self.nj] = ctrl
        self._put("ctrl", rows, full)
        self.action_delay.reset(rows, ctrl)
        if self.model.nhistory:  # the actuators' command history holds the current targets, not zeros
            h = self.t["history"]
            hist = self._row0["history"].repeat(n, 1)
            hist[:, self._hist_cols] = self.t["ctrl"][rows][:, self._hist_act]
            h[rows] = hist
        self.failed_t[rows] = False
        self.mjw.forward(self.mw, self.dw)  # derived quantities of every world (the others' are unchanged)

    # ------------------------------------------------------------------- step
    def step(self, joint_targets: np.ndarray, env_ids: IdsLike = None) -> None:
        """Hold PD targets (N, J) for ``decimation`` physics steps (all worlds step: Warp has no subsets)."""
        if env_ids is not None:
            raise ConfigError("the warp backend steps every world together (no env_ids)")
        ctrl = self.t["ctrl"]
        targets = self._val(joint_targets, ctrl)  # numpy from the host, or a tensor already on the device
        if tuple(targets.shape) != (self.num_envs, self.nj):
            raise ValueError(
                f"joint_targets must be ({self.num_envs}, {self.nj}), got {tuple(targets.shape)}"
            )
        if self.action_delay.max_delay > 0:
            self.action_delay.push(targets)
            targets = self.action_delay.get()
        ctrl[:, : self.nj] = targets + self._offset_t
        with self.wp.ScopedDevice(self.device):
            for _ in range(self.decimation):
                self.mjw.step(self.mw, self.dw)
            self._derive()
        q, v = self.t["qpos"], self.t["qvel"]
        self.failed_t |= ~(self.torch.isfinite(q).all(dim=1) & self.torch.isfinite(v).all(dim=1))

    def _derive(self) -> None:
        """Position and velocity quantities (and their sensors) at the new state, as the C backend's
        ``mjSTAGE_VEL``; contact forces stay those of the last substep in both."""
        m, d = self.mw, self.dw
        self.mjw.fwd_position(m, d)
        self.mjw.sensor_pos(m, d)
        self.mjw.fwd_velocity(m, d)
        self.mjw.sensor_vel(m, d)

    # ------------------------------------------------------------------ state
    def get_state(self, env_ids: IdsLike = None) -> np.ndarray:
        """(n, nq + nv + nu) qpos, qvel and ctrl of the worlds (float64 copies)."""
        ids = self._ids(env_ids)
        return np.concatenate([self._np(k)[ids].astype(np.float64) for k in ("qpos", "qvel", "ctrl")], axis=1)

    def set_state(self, states: np.ndarray, env_ids: IdsLike = None) -> None:
        rows = self._rows(env_ids)
        nq, nv = self.model.nq, self.model.nv
        s = np.asarray(states, dtype=np.float64)
        self._put("qpos", rows, s[:, :nq])
        self._put("qvel", rows, s[:, nq : nq + nv])
        self._put("ctrl", rows, s[:, nq + nv :])
        self.mjw.forward(self.mw, self.dw)

    # ------------------------------------------------------------ disturbance
    def set_body_wrench(self, body_id: int, force: np.ndarray, torque: np.ndarray | None = None,
                        env_ids: IdsLike = None) -> None:  # fmt: skip
        rows = self._rows(env_ids)
        t = self.t["xfrc_applied"]
        w = self.torch.zeros((len(rows), 6), dtype=t.dtype, device=t.device)
        w[:, :3] = self._val(force, t)
        if torque is not None:
            w[:, 3:] = self._val(torque, t)
        t[rows, int(body_id)] = w

    def clear_wrenches(self, env_ids: IdsLike = None) -> None:
        self._put("xfrc_applied", self._rows(env_ids), 0.0)

    def set_joint_torque(self, tau: np.ndarray, env_ids: IdsLike = None) -> None:
        t = self.t["qfrc_applied"]
        t[self._rows(env_ids)[:, None], self._dof_adr[None, :]] = self._val(tau, t)

    def kick_base(self, dv: np.ndarray, env_ids: IdsLike = None) -> None:
        """Add ``dv`` (n, 3) to the base's world linear velocity; velocity-dependent quantities follow."""
        d = self.scene.base_dof_adr
        t = self.t["qvel"]
        t[self._rows(env_ids), d : d + 3] += self._val(dv, t)
        with self.wp.ScopedDevice(self.device):
            self._derive()

    # --------------------------------------------------------------- action lag
    def set_action_lag(self, lag_steps: np.ndarray, env_ids: IdsLike = None) -> None:
        """Delay every actuator command of the worlds by ``lag_steps`` (n,) physics steps (MuJoCo Warp's
        native actuator delay: the scene must be built with ``SceneSpec.action_history``)."""
        rows = self._rows(env_ids)
        lag = self._val(lag_steps, rows).reshape(-1)
        if len(lag) and (int(lag.min()) < 0 or int(lag.max()) > self.max_action_lag):
            raise ValueError(f"action lag must lie in [0, {self.max_action_lag}] physics steps")
        if not self.model.nhistory:
            return  # only lag 0 fits a scene without history, and that is what it does
        t = self.tensor_model("actuator_delay")
        t[rows] = (lag.to(t.dtype) * self.physics_dt)[:, None]

    # ---------------------------------------------------- randomisation hooks
    def tensor_model(self, field: str):
        """A per-world model field as a torch tensor on the device (shared memory)."""
        return self.wp.to_torch(getattr(self.mw, field))

    def expand(self, field: str) -> np.ndarray:
        """Per-world (N, ...) host values of a model field in ``RANDOMISABLE``. Writes take effect at
        :meth:`set_const` (on the CPU device they are views and land at once; set_const then derives)."""
        if field not in RANDOMISABLE:
            raise ConfigError(
                f"the warp backend randomises {', '.join(RANDOMISABLE)} per world, not '{field}': "
                "use --backend mujoco"
            )
        if field not in self._host:
            self._host[field] = getattr(self.mw, field).numpy()  # a view on the CPU device, a copy from a GPU
        return self._host[field]

    def set_const(self, env_ids: IdsLike = None) -> None:
        """Send the expanded fields to the device and recompute the constants derived from them (subtree
        masses, inverse weights, actuator accelerations) for every world: it is one kernel pass, and a world
        whose fields did not change gets the same constants again."""
        self._ids(env_ids)
        self._offset_t.copy_(
            self.torch.as_tensor(self.actuation_offset)
        )  # the randomiser wrote it on the host
        with self.wp.ScopedDevice(self.device):
            if self.device != "cpu":
                for field, host in self._host.items():
                    getattr(self.mw, field).assign(host)
            groups = self.mjw.SetConstGroup.FIXED | self.mjw.SetConstGroup.INERT0
            self.mjw.set_const(self.mw, self.dw, groups=groups)


def make_sim(backend: str, scene: Scene, num_envs: int, threads: int = 1, device: str = "auto", **kw):
    """The batched simulator of ``backend`` (``mujoco``: C MuJoCo on CPU threads; ``warp``: MuJoCo Warp)."""
    if backend == "mujoco":
        from wbvla_cli.sim.batched import BatchedSim

        return BatchedSim(scene, num_envs, threads=threads, **kw)
    if backend == "warp":
        return WarpSim(scene, num_envs, device=device, **kw)
    raise ConfigError(f"unknown backend {backend!r} (mujoco or warp)")
