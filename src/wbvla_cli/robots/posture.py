"""Standing and squatting postures, computed from the model so they hold for any robot spec.

:func:`standing_qpos` places the default pose on the floor. :func:`squat_pose` lowers the pelvis by
``drop`` metres with the feet fixed flat, the pelvis orientation unchanged and the whole-body CoM kept
over the same floor point (statically balanced), solving for the base and leg joints by damped
Gauss-Newton on MuJoCo's Jacobians.
"""

from __future__ import annotations

import mujoco
import numpy as np

from wbvla_cli.errors import RobotError


def _geom_lowest_z(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> float:
    pos, rot, size = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g]
    t = m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * size
        return float((pos + corners @ rot.T)[:, 2].min())
    if t == mujoco.mjtGeom.mjGEOM_SPHERE:
        return float(pos[2] - size[0])
    if t in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER):
        axis = rot[:, 2] * size[1]
        return float(min(pos[2] + axis[2], pos[2] - axis[2]) - size[0])
    return float(pos[2] - m.geom_rbound[g])


def sole_height(scene, d: mujoco.MjData) -> float:
    """Lowest point of the feet's collision geoms (z, world), after kinematics in ``d``."""
    m = scene.model
    feet = set(scene.foot_ids.tolist())
    zs = [
        _geom_lowest_z(m, d, g)
        for g in range(m.ngeom)
        if m.geom_bodyid[g] in feet and (m.geom_contype[g] or m.geom_conaffinity[g])
    ]
    if not zs:
        raise RobotError(f"robot '{scene.robot.name}': the feet have no collision geoms")
    return min(zs)


def standing_qpos(scene, joint_pos: np.ndarray | None = None, clearance: float = 0.0005) -> np.ndarray:
    """Full qpos (nq,) with the robot at ``joint_pos`` (default pose), upright, soles on the floor."""
    m = scene.model
    d = mujoco.MjData(m)
    q = m.qpos0.copy()
    b = scene.base_qpos_adr
    q[b : b + 3] = 0.0
    q[b + 3 : b + 7] = [1.0, 0.0, 0.0, 0.0]
    q[scene.qpos_adr] = scene.robot.default_vector() if joint_pos is None else joint_pos
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    q[b + 2] = -sole_height(scene, d) + clearance
    return q


def _quat_err_world(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    local = np.zeros(3)
    mujoco.mju_subQuat(local, target, current)  # rotation taking current to target, in current's frame
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, current)
    return mat.reshape(3, 3) @ local


def squat_pose(scene, drop: float, iters: int = 200, tol: float = 1e-6) -> np.ndarray:
    """Joint targets (J,) in actuated order that lower the pelvis by ``drop`` m from the default stance."""
    m = scene.model
    robot = scene.robot
    d = mujoco.MjData(m)
    q0 = standing_qpos(scene)
    d.qpos[:] = q0
    mujoco.mj_forward(m, d)
    feet = [(f, d.xpos[f].copy(), d.xquat[f].copy()) for f in scene.foot_ids]
    pelvis = scene.pelvis_id
    pelvis_quat = d.xquat[pelvis].copy()
    pelvis_z = d.xpos[pelvis][2] - drop
    com_xy = d.subtree_com[pelvis][:2].copy()

    legs = robot.group_slice("legs")
    leg_dofs = scene.dof_adr[legs]
    bd = scene.base_dof_adr
    cols = np.concatenate([np.arange(bd, bd + 6), leg_dofs])
    lo = m.jnt_range[[m.joint(j).id for j in robot.legs], 0]
    hi = m.jnt_range[[m.joint(j).id for j in robot.legs], 1]
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    q = q0.copy()
    err_norm = np.inf
    for _ in range(iters):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        rows, errs = [], []
        for f, p_t, q_t in feet:
            mujoco.mj_jacBody(m, d, jacp, jacr, f)
            rows += [jacp.copy(), jacr.copy()]
            errs += [p_t - d.xpos[f], _quat_err_world(q_t, d.xquat[f])]
        mujoco.mj_jacBody(m, d, jacp, jacr, pelvis)
        rows += [jacr.copy(), jacp[2:3].copy()]
        errs += [_quat_err_world(pelvis_quat, d.xquat[pelvis]), np.array([pelvis_z - d.xpos[pelvis][2]])]
        mujoco.mj_jacSubtreeCom(m, d, jacp, pelvis)
        rows.append(jacp[:2].copy())
        errs.append(com_xy - d.subtree_com[pelvis][:2])
        J = np.vstack(rows)[:, cols]
        e = np.concatenate(errs)
        err_norm = float(np.linalg.norm(e))
        if err_norm < tol:
            break
        lam = 1e-4
        dx = np.linalg.solve(J.T @ J + lam * np.eye(J.shape[1]), J.T @ e)
        dq = np.zeros(m.nv)
        dq[cols] = dx
        mujoco.mj_integratePos(m, q, dq, 1.0)
        ql = q[scene.qpos_adr[legs]]
        q[scene.qpos_adr[legs]] = np.clip(ql, lo, hi)
    if err_norm > 1e-3:
        raise RobotError(
            f"robot '{robot.name}': no squat posture lowers the pelvis by {drop:.3f} m (residual {err_norm:.3g})"
        )
    out = robot.default_vector()
    out[legs] = q[scene.qpos_adr[legs]]
    return out


def static_joint_torques(scene, qpos: np.ndarray) -> np.ndarray:
    """Joint torques (J,) that hold ``qpos`` still with both feet on the floor.

    Static equilibrium: tau = g(q) - J_c^T w, where g is the generalised gravity force and w stacks
    the two feet's contact wrenches (at the sole centres). The wrenches are the least-norm solution
    that balances the floating base's six rows, so the weight is shared by the feet.
    """
    m = scene.model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    d.qacc[:] = 0.0
    d.qvel[:] = 0.0
    mujoco.mj_rne(m, d, 0, d.qfrc_inverse)
    g = d.qfrc_inverse.copy()  # (nv,) gravity only (qvel = qacc = 0)
    jacs = []
    for f in scene.foot_ids:
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        sole = d.xpos[f].copy()
        sole[2] = 0.0
        mujoco.mj_jac(m, d, jacp, jacr, sole, f)
        jacs.append(np.vstack([jacp, jacr]))
    Jc = np.vstack(jacs)  # (12, nv)
    bd = scene.base_dof_adr
    base = np.arange(bd, bd + 6)
    w = np.linalg.lstsq(Jc[:, base].T, g[base], rcond=None)[0]
    tau = g - Jc.T @ w
    return tau[scene.dof_adr]


def compensated_targets(scene, joint_pos: np.ndarray) -> np.ndarray:
    """PD targets whose steady state is ``joint_pos`` (J,) under gravity: q* + tau_static / kp."""
    q = standing_qpos(scene, joint_pos)
    kp, _, tl = scene.robot.gain_vectors()
    tau = np.clip(static_joint_torques(scene, q), -tl, tl)
    return joint_pos + tau / kp
