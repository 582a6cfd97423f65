"""Task demonstrations in memory: frames, instruction, robot state s_t and the whole-body action per step.

A demonstration store is a clip store of ``domain = "task"`` clips (``collect-ego --synthetic teleop`` or a
teleoperated recording in the same layout, docs/tasks.md) with the per-frame arrays ``arm_targets`` (T, 14),
``gripper`` (T, 2), ``loco_command`` (T, 4), ``arm_joints`` (T, 14), ``joint_pos`` (T, J) and
``stance_height`` (T,).

The robot state s_t is the measured arm joints and the pelvis height: what the robot's encoders give at the
policy tick (paper Sec. 3.1: "s_t the current robot state"); the measured gripper joints are kept beside them
and join s_t with ``--gripper-state``. Off by default, measured: with them the decoder learns to copy the
gripper's own state (right on every step but the one where the demonstration closes it) and never closes.
The pelvis height is the same trap for h*: the executor moves the pelvis to the commanded h* within a few
ticks and holds it there, so on all but the few steps where the demonstration starts a squat, h* equals the
measured height; ``--no-height-state`` leaves it out of s_t (docs/vla.md: measured).

With ``--command-state`` s_t also holds the locomotion flags executed since the instruction, summed per axis
(:func:`command_sums`): the policy's own dead reckoning of what it commanded, which it keeps itself at run
time (finetune/policy.py) and no sensor gives. It tells apart the ticks whose view barely differs (before
and after a one-tick step, at the start and after a walk), the onsets an image and a clock leave ambiguous.
Demonstrations whose executed flags are not the recorded ones (DAgger, DART on the base) are refused with it.

With ``--scene-weight`` the stores' ``scene_pose`` (T, 3) is read too: where the task's object lies in the
pelvis heading frame and the pelvis yaw in the scene, recorded by the simulator for training alone. It is
the target of an auxiliary head (finetune/model.py), never an input: the policy still acts from the image,
the instruction and s_t.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wbvla_cli.contracts import ARM_DOF, COMMAND_DIM, GRIPPERS
from wbvla_cli.errors import ConfigError

ACTION_ARRAYS = {"arm_targets": ARM_DOF, "gripper": GRIPPERS, "loco_command": COMMAND_DIM}
STATE_ARRAYS = {"arm_joints": ARM_DOF, "stance_height": 1}
STATE_DIM = ARM_DOF + GRIPPERS + 1  # measured arm joints, gripper joints, pelvis height (the full state kept)


def state_columns(gripper_state: bool, height_state: bool = True) -> np.ndarray:
    """The columns of the full state that s_t reads: arm joints, the gripper joints with ``gripper_state``,
    the pelvis height with ``height_state``."""
    cols = list(range(ARM_DOF)) + (list(range(ARM_DOF, ARM_DOF + GRIPPERS)) if gripper_state else [])
    return np.array([*cols, *([STATE_DIM - 1] if height_state else [])], dtype=np.int64)


def state_dim(gripper_state: bool, time_state: bool, height_state: bool = True, time_log: float = 0.0,
              command_state: bool = False) -> int:  # fmt: skip
    """Width of the decoder's s_t: the columns of :func:`state_columns`, the clock with ``time_state``
    (one column, two with ``time_log``: :func:`clock`) and the executed flags' sums with ``command_state``."""
    return (len(state_columns(gripper_state, height_state)) + int(time_state) + int(time_log > 0)
            + FLAGS * int(command_state))  # fmt: skip


def command_sums(flags: np.ndarray) -> np.ndarray:
    """(T, FLAGS) float64: at each step the locomotion flags executed before it (classes 0..2 of ``flags``,
    (T, FLAGS), read as -1, 0, 1), summed per axis: 0 at the first step, one more per tick of a forward walk."""
    f = np.asarray(flags, np.float64) - 1.0
    out = np.zeros_like(f)
    out[1:] = np.cumsum(f[:-1], 0)
    return out


def command_columns(sums: np.ndarray, norm: dict[str, list[float]]) -> np.ndarray:
    """(N, FLAGS) float32: :func:`command_sums` rows as s_t's columns, normalised by the demonstrations'."""
    mean, std = (np.asarray(norm[k], np.float64) for k in ("command_mean", "command_std"))
    return ((np.asarray(sums, np.float64) - mean) / std).astype(np.float32)


def clock(t: np.ndarray, norm: dict[str, list[float]], time_log: float = 0.0) -> np.ndarray:
    """(N, 1 or 2) float32: the seconds since the instruction ``t`` (N,) as s_t's clock columns, normalised
    by the demonstrations' statistics: t itself, and with ``time_log`` > 0 log(1 + t / time_log). The linear
    clock spends its resolution on the whole episode, so the first ticks (t = 0, 0.1, 0.2 s, where an
    operator's first step or turn starts and stops) differ by a hundredth of its spread and a decoder cannot
    tell them apart; the logarithmic one (time_log = 0.1 s) keeps ticks 0 and 1 about 0.7 of its spread
    apart."""
    t = np.asarray(t, np.float64)
    cols = [(t - norm["time_mean"][0]) / norm["time_std"][0]]
    if time_log > 0:
        cols.append((np.log1p(t / time_log) - norm["timelog_mean"][0]) / norm["timelog_std"][0])
    return np.stack(cols, -1).astype(np.float32)


REG_DIM = ARM_DOF + 1  # regressed: arm targets, h*
SCENE_DIM = 3  # the auxiliary target: the object's x, y in the pelvis heading frame (m), the pelvis yaw (rad)
FLAGS = 3  # s_x, s_y, s_psi, each in {-1, 0, 1} (classes 0, 1, 2)
HEIGHT_LEVEL_TOL = 0.005  # m: demonstrated h* values closer than this are one stance level
MAX_HEIGHT_LEVELS = 16
KEYFRAME_HEIGHT_M = 0.01  # an h* this far from the measured pelvis height is a squat or rise under way


@dataclass
class Demos:
    frames: list[np.ndarray]  # per clip (T, H, W, 3) uint8
    state: list[np.ndarray]  # per clip (T, STATE_DIM)
    reg: list[np.ndarray]  # per clip (T, REG_DIM): arm targets, h*
    grip: list[np.ndarray]  # per clip (T, GRIPPERS) float: 1 closed (closure >= 0.5), 0 open
    flags: list[np.ndarray]  # per clip (T, 3) int64 classes 0..2
    instruction: list[str]
    task: list[str]
    split: list[str]
    robot: str
    image_size: int
    stores: list[str] = field(default_factory=list)
    fps: list[float] = field(default_factory=list)  # per clip: frames per second of its recording
    dart: int = 0  # demonstrations kept that executed flags not recorded (collect-ego --loco-noise)
    failed: int = 0  # demonstrations left out: the operator's own episode failed (a recorded failure)
    dagger: int = 0  # DAgger episodes kept (a learner drove, the operator labelled), whatever their outcome
    scene: list[np.ndarray] = field(default_factory=list)  # per clip (T, SCENE_DIM), with load(scene=True)

    def keyframes(self, c: int) -> np.ndarray:
        """(T,) bool: the steps of clip ``c`` where the demonstration departs from what the robot is already
        doing: a gripper command or a locomotion flag other than the previous step's (before the first step:
        open hands, no flag), or an h* more than KEYFRAME_HEIGHT_M from the measured pelvis height (a squat or
        a rise commanded and not yet reached). On every other step copying the state or the last action is
        right, which is how a behaviour-cloned policy learns never to start anything (Wen et al., "Keyframe-
        focused visual imitation learning", ICML 2021)."""
        grip = np.concatenate([np.zeros((1, GRIPPERS), np.float32), self.grip[c]])
        flags = np.concatenate([np.ones((1, FLAGS), np.int64), self.flags[c]])
        changed = (grip[1:] != grip[:-1]).any(1) | (flags[1:] != flags[:-1]).any(1)
        return changed | (np.abs(self.reg[c][:, ARM_DOF] - self.state[c][:, -1]) > KEYFRAME_HEIGHT_M)

    def train_clips(self) -> list[int]:
        return [i for i, s in enumerate(self.split) if s == "train"]

    def index(self, split: str) -> np.ndarray:
        """(N, 2) (clip, t) of every step of the clips of ``split``."""
        rows = [np.stack([np.full(len(f), c), np.arange(len(f))], 1) for c, f in enumerate(self.frames)
                if self.split[c] == split]  # fmt: skip
        return np.concatenate(rows) if rows else np.zeros((0, 2), dtype=np.int64)

    def targets(self, idx: np.ndarray, chunk: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The action chunk a_t .. a_{t+chunk-1} of each (clip, t) as (regression, gripper, flags); past a
        clip's end its last action repeats."""
        reg = np.empty((len(idx), chunk, REG_DIM), np.float32)
        grip = np.empty((len(idx), chunk, GRIPPERS), np.float32)
        fl = np.empty((len(idx), chunk, FLAGS), np.int64)
        for i, (c, t) in enumerate(idx):
            ts = np.minimum(np.arange(t, t + chunk), len(self.reg[c]) - 1)
            reg[i], grip[i], fl[i] = self.reg[c][ts], self.grip[c][ts], self.flags[c][ts]
        return reg, grip, fl


def lead_closings(grip: np.ndarray, lead: int) -> np.ndarray:
    """(T, GRIPPERS) 0/1 commands with each closing moved ``lead`` steps earlier (openings stay)."""
    out = grip.copy()
    if lead <= 0:
        return out
    for k in range(grip.shape[1]):
        for t in np.flatnonzero((grip[1:, k] > 0.5) & (grip[:-1, k] < 0.5)) + 1:
            out[max(0, t - lead) : t, k] = 1.0
    return out


def load(paths: list[str], grip_lead: int = 0, scene: bool = False) -> Demos:
    """Every task clip of the stores, checked for the action layout, one robot and one image size;
    ``grip_lead``: each gripper closing is labelled that many 10 Hz steps early (:func:`lead_closings`);
    ``scene``: each clip's ``scene_pose`` too (the auxiliary target of ``--scene-weight``)."""
    from wbvla_cli.data.store import ClipStore

    d = Demos([], [], [], [], [], [], [], [], robot="", image_size=0)
    for path in paths:
        with ClipStore(path) as st:
            clips = [i for i, c in enumerate(st.clips) if c.domain == "task"]
            if not clips:
                raise ConfigError(f"store {st.path} holds no task demonstrations (domain 'task' clips)")
            if st.height != st.width:
                raise ConfigError(
                    f"store {st.path} holds {st.width}x{st.height} frames; square frames expected"
                )
            if d.image_size and st.height != d.image_size:
                raise ConfigError(f"store {st.path} holds {st.height}px frames, the others {d.image_size}px")
            d.image_size = st.height
            for ci in clips:
                a = st.segment_attrs(ci)
                if a.get("dagger"):  # DAgger: the operator's labels hold whoever drove and however it ended
                    d.dagger += 1
                elif not bool(a.get("success", True)):  # a failed demonstration teaches the failure
                    d.failed += 1
                    continue
                if float(a.get("loco_noise", 0.0) or 0.0) > 0:
                    d.dart += 1
                robot = str(a.get("robot", ""))
                if d.robot and robot != d.robot:
                    raise ConfigError(f"store {st.path} holds demonstrations of robot '{robot}', the others of "
                                      f"'{d.robot}'")  # fmt: skip
                d.robot = robot
                grip_idx = gripper_joints(robot, str(st.path))
                arrays = {}
                dims = {**ACTION_ARRAYS, **STATE_ARRAYS, "joint_pos": None,
                        **({"scene_pose": SCENE_DIM} if scene else {})}  # fmt: skip
                for name, dim in dims.items():
                    v = st.per_frame(ci, name)
                    if v is None and name == "scene_pose":
                        raise ConfigError(f"store {st.path}: clip {st.clips[ci].clip_id} has no 'scene_pose' array "
                                          "(--scene-weight needs demonstrations recorded by collect-ego --synthetic "
                                          "teleop since it records one)")  # fmt: skip
                    if v is None:
                        raise ConfigError(f"store {st.path}: clip {st.clips[ci].clip_id} has no '{name}' array "
                                          "(not a demonstration of the whole-body action layout)")  # fmt: skip
                    v = np.asarray(v, np.float32).reshape(len(v), -1)
                    if name == "joint_pos" and v.shape[1] <= int(grip_idx.max(initial=0)):
                        raise ConfigError(f"store {st.path}: 'joint_pos' has {v.shape[1]} joints, robot '{robot}' "
                                          "actuates more (another robot or layout)")  # fmt: skip
                    if dim is not None and v.shape[1] != dim:
                        raise ConfigError(f"store {st.path}: '{name}' has {v.shape[1]} values per step, the action "
                                          f"layout has {dim} (another robot or layout)")  # fmt: skip
                    arrays[name] = v
                n = min(len(v) for v in arrays.values())
                if n < 1:
                    continue
                cmd = arrays["loco_command"][:n]
                d.frames.append(np.asarray(st.frames(ci))[:n])
                d.state.append(np.concatenate([arrays["arm_joints"][:n], arrays["joint_pos"][:n, grip_idx],
                                               arrays["stance_height"][:n]], 1))  # fmt: skip
                d.reg.append(np.concatenate([arrays["arm_targets"][:n], cmd[:, 3:4]], 1))
                d.grip.append(lead_closings((arrays["gripper"][:n] >= 0.5).astype(np.float32), grip_lead))
                d.flags.append((np.clip(np.round(cmd[:, :3]), -1, 1) + 1).astype(np.int64))
                d.instruction.append(str(st.clips[ci].instruction or a.get("instruction", "")))
                d.task.append(str(a.get("task", "")))
                d.split.append(st.clips[ci].split)
                d.fps.append(float(st.clips[ci].fps))
                if scene:
                    d.scene.append(arrays["scene_pose"][:n])
        d.stores.append(str(Path(path)))
    if not any(s == "train" for s in d.split):
        raise ConfigError("the demonstration stores have no training clips")
    return d


def gripper_joints(robot: str, where: str) -> np.ndarray:
    """Indices of the robot's gripper joints in its actuated-joint order (the layout of ``joint_pos``)."""
    from wbvla_cli.errors import RobotError
    from wbvla_cli.robots import registry

    try:
        spec = registry.get(robot)
    except RobotError as e:  # say which store named it
        raise ConfigError(f"store {where}: {e}") from e
    if len(spec.grippers) != GRIPPERS:
        raise ConfigError(f"store {where}: robot '{robot}' has {len(spec.grippers)} grippers, the action layout "
                          f"{GRIPPERS}")  # fmt: skip
    order = list(spec.actuated_joints)
    return np.array([order.index(j) for j in spec.grippers])


def flag_class_weights(d: Demos, power: float) -> np.ndarray:
    """(FLAGS, 3) weights of the flag classes {-1, 0, 1} per axis: frequency over the training clips' steps to
    the power -``power`` (0: all ones, 1: inverse frequency), scaled so that the mean weight over those steps'
    labels is 1; a class the training clips never hold gets 0."""
    flags = np.concatenate([d.flags[c] for c in d.train_clips()] or [np.zeros((0, FLAGS), np.int64)])
    out = np.zeros((FLAGS, 3))
    for a in range(FLAGS):
        freq = np.bincount(flags[:, a], minlength=3) / max(len(flags), 1)
        w = np.where(freq > 0, np.maximum(freq, 1e-12) ** -power, 0.0)
        out[a] = w / max(float((freq * w).sum()), 1e-12)
    return out.astype(np.float32)


def height_levels(d: Demos, tol: float = HEIGHT_LEVEL_TOL, most: int = MAX_HEIGHT_LEVELS) -> np.ndarray:
    """The stance heights h* the training demonstrations hold, for ``--height-classes``: the sorted values
    split where two neighbours lie more than ``tol`` apart, each level the mean of its group. The scripted
    operator commands a few discrete heights (stand, squat to the carton, to the box, ...); a recording whose
    h* moves continuously has no levels to classify and is refused."""
    h = np.sort(np.concatenate([d.reg[i][:, ARM_DOF] for i in d.train_clips()]).astype(np.float64))
    groups = np.split(h, np.flatnonzero(np.diff(h) > tol) + 1)
    wide = [g for g in groups if g[-1] - g[0] > 2 * tol]
    why = "--height-classes needs a few held stance heights; regress h* (the default)"
    if wide:
        raise ConfigError(f"the demonstrations' h* moves continuously from {wide[0][0]:.3f} to {wide[0][-1]:.3f} m: "
                          f"{why}")  # fmt: skip
    if len(groups) > most:
        raise ConfigError(f"the demonstrations' h* takes {len(groups)} levels {tol * 1000:.0f} mm apart (more than "
                          f"{most}): {why}")  # fmt: skip
    return np.array([g.mean() for g in groups])


def height_class(h: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """The index of the nearest level of each h* (any shape) as int64."""
    return np.abs(np.asarray(h, np.float64)[..., None] - levels).argmin(-1).astype(np.int64)


def normalisation(d: Demos, time_log: float = 0.0, command_state: bool = False) -> dict[str, list[float]]:
    """Mean and std of the state, the regressed actions, the clock (:func:`clock`) and with ``command_state``
    the executed flags' sums (:func:`command_sums`) over the training clips (saved with the model)."""
    tr = d.train_clips()
    out = {}
    for key, arrs in (("state", d.state), ("reg", d.reg)):
        x = np.concatenate([arrs[i] for i in tr])
        out[f"{key}_mean"] = x.mean(0).tolist()
        out[f"{key}_std"] = np.maximum(x.std(0), 1e-3).tolist()
    if d.scene:  # the auxiliary scene target (--scene-weight)
        x = np.concatenate([d.scene[i] for i in tr])
        out["scene_mean"], out["scene_std"] = x.mean(0).tolist(), np.maximum(x.std(0), 1e-3).tolist()
    t = np.concatenate([np.arange(len(d.frames[i])) / d.fps[i] for i in tr])  # s since the instruction
    out["time_mean"], out["time_std"] = [float(t.mean())], [float(max(t.std(), 1e-3))]
    if time_log > 0:
        lt = np.log1p(t / time_log)
        out["timelog_mean"], out["timelog_std"] = [float(lt.mean())], [float(max(lt.std(), 1e-3))]
    if command_state:  # in ticks: an axis the demonstrations never move keeps a spread of one tick
        c = np.concatenate([command_sums(d.flags[i]) for i in tr])
        out["command_mean"], out["command_std"] = c.mean(0).tolist(), np.maximum(c.std(0), 1.0).tolist()
    return out
