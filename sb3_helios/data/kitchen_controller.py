"""A damped-least-squares Cartesian controller for the Franka arm of FrankaKitchen-v1.

It reads the simulator state (site poses, the Jacobian, the bias forces) as a perception
stand-in and returns an ordinary joint-velocity action in [-1, 1]: it never writes the state.
"""

from __future__ import annotations

import math

import gymnasium as gym
import mujoco
import numpy as np

#: Position-servo gains of the 9 actuators (joints 1-4, 5-7, fingers), from the model.
_N_ARM = 7
#: One action unit moves the servo target by 2 rad/s * 0.08 s.
_ACTION_SCALE = 0.16
#: Finger-pad centre, along the approach axis (site z) of ``end_effector``.
PAD_OFFSET = 0.02
#: Fingers open / closed (per-finger slide position).
FINGER_OPEN = 0.04
FINGER_CLOSED = 0.0


def rot_z(angle: float) -> np.ndarray:
    """Rotation about the world z axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle: float) -> np.ndarray:
    """Rotation about the world y axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation of ``angle`` about the unit ``axis`` (Rodrigues)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


#: Hand frame (columns = site x, y, z in world) for "approach along +y, fingers split along x":
#: the pose of the arm at reset, squared up.
HAND_FORWARD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
#: Same approach, the hand turned 90 degrees about the approach axis: fingers split vertically.
HAND_FORWARD_VERTICAL = rot_axis(np.array([0.0, 1.0, 0.0]), -np.pi / 2) @ HAND_FORWARD


def rotation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-frame rotation vector taking ``current`` to ``target`` (both 3x3)."""
    r_err = target @ current.T
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, r_err.reshape(-1))
    vel = np.empty(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


class CartesianController:
    """Drive the finger-pad point of the Franka hand to a pose with joint-velocity actions.

    Each call computes one damped-least-squares step on the 6-D pose error (position
    step capped at ``max_step``, rotation at ``max_rot``), pulls the null space towards the
    reset posture, clamps to the joint limits, and adds the gravity feed-forward
    ``qfrc_bias / kp`` so the position servos hold the arm instead of letting it sag.

    :param env: a FrankaKitchen-v1 env (any wrapper around it).
    :param damping: the DLS damping lambda.
    :param null_gain: pull per step of the null space towards the reset posture.
    """

    def __init__(self, env: gym.Env, damping: float = 0.05, null_gain: float = 0.05) -> None:
        kitchen = env.unwrapped
        self._robot = kitchen.robot_env
        self.model: mujoco.MjModel = kitchen.model
        self.data: mujoco.MjData = kitchen.data
        self.site_id = self.model.site("end_effector").id
        self.kp = self.model.actuator_gainprm[:, 0].copy()
        self.damping = float(damping)
        self.null_gain = float(null_gain)
        self.q_home = np.asarray(kitchen.robot_env.init_qpos[:_N_ARM], dtype=float).copy()
        # Joint limits of the servo targets the env accepts, shrunk by a small margin.
        bounds = self._robot.robot_pos_bound[:_N_ARM]
        jnt = self.model.jnt_range[:_N_ARM]
        self.q_low = np.maximum(bounds[:, 0], jnt[:, 0]) + 0.05
        self.q_high = np.minimum(bounds[:, 1], jnt[:, 1]) - 0.05
        self._jacp = np.zeros((3, self.model.nv))
        self._jacr = np.zeros((3, self.model.nv))

    # --- perception -------------------------------------------------------------------
    def hand_rotation(self) -> np.ndarray:
        """The ``end_effector`` site frame (3x3, columns in world)."""
        return self.data.site_xmat[self.site_id].reshape(3, 3).copy()

    def pad_position(self, pad_offset: float = PAD_OFFSET) -> np.ndarray:
        """World position of the finger-pad point (site origin + offset along approach)."""
        rot = self.data.site_xmat[self.site_id].reshape(3, 3)
        return self.data.site_xpos[self.site_id] + pad_offset * rot[:, 2]

    def finger_opening(self) -> float:
        """Mean slide position of the two fingers (0 closed, 0.04 open)."""
        return float(self.data.qpos[7:9].mean())

    # --- control ----------------------------------------------------------------------
    def action(
        self,
        target_pos: np.ndarray,
        target_rot: np.ndarray | None,
        finger: float,
        max_step: float = 0.03,
        max_rot: float = 0.15,
        pad_offset: float = PAD_OFFSET,
        rot_weight: float = 1.0,
    ) -> np.ndarray:
        """One joint-velocity action that moves the pad point towards ``target_pos``.

        :param target_rot: desired hand frame (3x3); ``None`` leaves orientation free.
        :param finger: desired per-finger opening in [0, 0.04].
        :param max_step: cap of the Cartesian position step per env step (metres).
        :param max_rot: cap of the rotation step per env step (radians).
        """
        model, data = self.model, self.data
        rot = data.site_xmat[self.site_id].reshape(3, 3)
        r = pad_offset * rot[:, 2]
        pad = data.site_xpos[self.site_id] + r
        mujoco.mj_jacSite(model, data, self._jacp, self._jacr, self.site_id)
        jr = self._jacr[:, :_N_ARM]
        # The pad point is rigidly offset from the site: v_pad = v_site + w x r = v_site - [r]x w.
        skew = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
        jp = self._jacp[:, :_N_ARM] - skew @ jr
        err_p = np.asarray(target_pos, dtype=float) - pad
        norm = math.sqrt(err_p @ err_p)
        if norm > max_step:
            err_p = err_p * (max_step / norm)
        if target_rot is None:
            jac, err = jp, err_p
        else:
            err_r = rotation_error(rot, target_rot)
            angle = math.sqrt(err_r @ err_r)
            if angle > max_rot:
                err_r = err_r * (max_rot / angle)
            jac = np.vstack([jp, rot_weight * jr])
            err = np.concatenate([err_p, rot_weight * err_r])
        q = data.qpos[:_N_ARM]
        null = self.null_gain * (self.q_home - q)
        low, high = self.q_low - q, self.q_high - q
        damp = self.damping**2 * np.eye(len(err))
        free = np.ones(_N_ARM, dtype=bool)
        dq = np.zeros(_N_ARM)
        # A joint that the step would push past its limit is pinned there and the task is
        # re-solved with the others (clamping after the fact loses the whole step).
        for _ in range(3):
            jf = jac[:, free]
            resid = err - jac[:, ~free] @ dq[~free]
            # DLS step plus the null-space pull, (I - J+ J) null, from one solve.
            sol = np.linalg.solve(jf @ jf.T + damp, np.column_stack([resid, jf @ null[free]]))
            dq[free] = jf.T @ sol[:, 0] + null[free] - jf.T @ sol[:, 1]
            over = free & ((dq < low) | (dq > high))
            if not over.any():
                break
            dq[over] = np.clip(dq[over], low[over], high[over])
            free &= ~over
            if not free.any():
                break
        dq = np.clip(dq, low, high)
        # Servo target = last noisy observed qpos + 0.16 * a: aim it at q + dq + bias / kp.
        last_obs = self._robot._last_robot_qpos
        arm = (q - last_obs[:_N_ARM] + dq + data.qfrc_bias[:_N_ARM] / self.kp[:_N_ARM]) / _ACTION_SCALE
        fingers = (finger - last_obs[7:9] + data.qfrc_bias[7:9] / self.kp[7:9]) / _ACTION_SCALE
        return np.clip(np.concatenate([arm, fingers]), -1.0, 1.0)
