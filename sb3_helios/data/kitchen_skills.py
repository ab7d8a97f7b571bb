"""Scripted skills for the 7 FrankaKitchen-v1 tasks, closed-loop on the current sim state.

Each skill is a small state machine written as a generator: every ``next()`` reads the
current state (site poses, joint angles) and yields one joint-velocity action for
``env.step``. Nothing here writes the simulator state. Randomised approach offsets, push
extents, turn targets and speeds make the play data diverse. A :class:`SkillPace` sets the
scripts' timing (``v1``: the original ~85 steps a task; ``v2``: paced to fit the 4 benchmark
tasks into FrankaKitchen-v1's own 280-step episodes).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from gymnasium_robotics.envs.franka_kitchen.kitchen_env import (
    BONUS_THRESH,
    OBS_ELEMENT_GOALS,
    OBS_ELEMENT_INDICES,
)

from sb3_helios.common.errors import HeliosError
from sb3_helios.data.kitchen_controller import (
    FINGER_CLOSED,
    FINGER_OPEN,
    HAND_FORWARD,
    HAND_FORWARD_VERTICAL,
    CartesianController,
    rot_axis,
    rot_y,
    rot_z,
    rotation_error,
)

#: Most env steps a skill may take (its time-out) in the v1 pace; the chain planner budgets with these.
_STEP_BUDGET_V1: dict[str, int] = {
    "microwave": 160,
    "kettle": 200,
    "bottom burner": 110,
    "top burner": 110,
    "light switch": 130,
    "slide cabinet": 100,
    "hinge cabinet": 300,
}
#: Typical steps a skill takes from a neutral pose in the v1 pace (measured); used to plan chains.
_TYPICAL_STEPS_V1: dict[str, int] = {
    "microwave": 105,
    "kettle": 140,
    "bottom burner": 65,
    "top burner": 55,
    "light switch": 60,
    "slide cabinet": 65,
    "hinge cabinet": 180,
}


@dataclass(frozen=True)
class SkillPace:
    """Timing of the scripts: step caps, tolerances, settle steps, how far past "done" to go.

    The field defaults are the ``v1`` pace (the scripts of ``helios/kitchen-scripted-v1``,
    ~85 steps a task); :data:`PACES` holds every named pace. A pair ``(lo, hi)`` is a range
    drawn per run (its middle in the nominal script). "stop" margins are how far inside the
    env's success threshold (``BONUS_THRESH``) a joint is pushed before letting go.
    """

    name: str = "v1"
    #: Time-out of each skill and its typical length from a neutral pose (chain planning).
    step_budget: Mapping[str, int] = field(default_factory=lambda: dict(_STEP_BUDGET_V1))
    typical_steps: Mapping[str, int] = field(default_factory=lambda: dict(_TYPICAL_STEPS_V1))
    #: Free-space move to a pre-pose: Cartesian step cap and tolerance.
    pre_step: float = 0.07
    pre_tol: float = 0.03
    #: Last approach onto a handle / knob / lever: step cap and tolerance.
    approach_step: float = 0.025
    approach_tol: float = 0.008
    #: Steps the fingers get to close on a handle / open off it.
    close_steps: int = 4
    open_steps: int = 3
    #: Back-off after a skill: step cap, tolerance and step limit.
    back_step: float = 0.04
    back_tol: float = 0.03
    back_max: int = 10
    # --- burner knobs
    knob_pre: tuple[float, float] = (0.08, 0.14)
    knob_stop: tuple[float, float] = (0.12, 0.2)
    knob_turn: tuple[float, float] = (0.12, 0.2)
    knob_back: tuple[float, float] = (0.08, 0.12)
    #: Tilt of the knob approach about world x (radians; 0 = level).
    knob_pitch: float = 0.0
    # --- light switch
    light_pre: tuple[float, float] = (0.10, 0.16)
    light_start_step: float = 0.03
    light_start_tol: float = 0.01
    light_stop: tuple[float, float] = (0.1, 0.18)
    light_push: tuple[float, float] = (0.02, 0.03)
    light_back: tuple[float, float, float] = (0.03, -0.12, 0.0)
    # --- slide cabinet
    slide_pre: tuple[float, float] = (0.10, 0.16)
    slide_start_step: float = 0.03
    slide_start_tol: float = 0.012
    slide_stop: tuple[float, float] = (0.05, 0.12)
    slide_push: tuple[float, float] = (0.025, 0.035)
    slide_back: float = 0.12
    # --- doors (microwave, hinge cabinet)
    door_pre: tuple[float, float] = (0.08, 0.13)
    door_approach_tol: float = 0.01
    door_follow_step: float = 0.035
    door_back: tuple[float, float] = (0.08, 0.12)
    door_back_max: int = 12
    #: Steps without progress before a re-grasp, and the pre-pose depth of a re-grasp (x door_pre).
    door_stall: int = 4
    #: How far ahead of the door angle (radians) the hand aims while following it, per task
    #: (absent: 0.08-0.12).
    door_lead: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    #: Weight of the hand orientation against the handle position while following the door.
    door_rot_weight: float = 1.0
    door_regrasp_pre: float = 1.0
    #: Door angle to open to, per task (overrides the skill's ``open_to``; absent: the skill's).
    open_to: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    # --- kettle
    kettle_pre: tuple[float, float] = (0.05, 0.09)
    kettle_entry: tuple[float, float] = (0.045, 0.06)
    kettle_grip_steps: int = 5
    kettle_lift: tuple[float, float] = (0.12, 0.15)
    kettle_lift_max: int = 12
    kettle_carry_step: tuple[float, float] = (0.025, 0.035)
    kettle_carry_tol: float = 0.015
    kettle_lower_step: float = 0.02
    kettle_lower_tol: float = 0.012
    kettle_release_steps: int = 4
    kettle_back: tuple[float, float] = (0.16, 0.22)
    kettle_back_y: float = 0.45
    kettle_back_step: float = 0.05
    kettle_clear: tuple[float, float] = (0.08, 0.15)
    kettle_clear_step: float = 0.05
    kettle_clear_tol: float = 0.04
    kettle_clear_max: int = 10


#: The original scripts (``helios/kitchen-scripted-v1``).
PACE_V1 = SkillPace()


def task_distance(data, task: str) -> float:
    """Distance of ``task``'s joints to their goal, as the env measures it (true state)."""
    return float(np.linalg.norm(data.qpos[OBS_ELEMENT_INDICES[task]] - OBS_ELEMENT_GOALS[task]))


def task_done(data, task: str, margin: float = 0.0) -> bool:
    """Whether ``task`` is within the env's success threshold (minus ``margin``)."""
    return task_distance(data, task) < BONUS_THRESH - margin


class ScriptedSkill(ABC):
    """Base class: waypoint helpers on a :class:`CartesianController`.

    :param controller: the controller bound to the env the skill acts in.
    :param rng: source of the per-run randomisation.
    :param speed: scale of the Cartesian step caps (1.0 = nominal).
    :param randomize: draw approach offsets etc. at random (False: nominal script).
    :param pace: the scripts' timing (:data:`PACES`; default the latest, :data:`DEFAULT_PACE`).
    """

    task: str = ""

    def __init__(
        self,
        controller: CartesianController,
        rng: np.random.Generator | None = None,
        speed: float = 1.0,
        randomize: bool = True,
        pace: SkillPace | str | None = None,
    ) -> None:
        self.pace = get_pace(pace)
        self.c = controller
        self.data = controller.data
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.speed = float(speed)
        self.randomize = bool(randomize)
        self.steps = 0

    # --- randomisation -----------------------------------------------------------------
    def jitter(self, scale: float, size: int | None = None) -> np.ndarray | float:
        """Uniform noise in [-scale, scale] (zero when not randomising)."""
        if not self.randomize:
            return np.zeros(size) if size else 0.0
        return self.rng.uniform(-scale, scale, size=size)

    def pick(self, low: float, high: float) -> float:
        """A value in [low, high]: uniform when randomising, else the middle."""
        return float(self.rng.uniform(low, high)) if self.randomize else 0.5 * (low + high)

    # --- primitives --------------------------------------------------------------------
    def act(self, pos, rot, finger: float, step: float = 0.03, **kw) -> np.ndarray:
        """One controller action (counts the step)."""
        self.steps += 1
        return self.c.action(np.asarray(pos, float), rot, finger, max_step=step * self.speed, **kw)

    def move(
        self,
        pos,
        rot,
        finger: float,
        tol: float = 0.015,
        max_steps: int = 40,
        step: float = 0.04,
        rot_tol: float = 0.15,
    ) -> Iterator[np.ndarray]:
        """Go to a pose; stop when within ``tol`` (and ``rot_tol``) or after ``max_steps``."""
        pos = np.asarray(pos, float)
        for _ in range(max_steps):
            pos_ok = np.linalg.norm(self.c.pad_position() - pos) < tol
            rot_ok = rot is None or np.linalg.norm(rotation_error(self.c.hand_rotation(), rot)) < rot_tol
            if pos_ok and rot_ok:
                return
            yield self.act(pos, rot, finger, step=step)

    def grip(self, pos, rot, finger: float, n: int = 4) -> Iterator[np.ndarray]:
        """Hold the pose for ``n`` steps while the fingers go to ``finger``."""
        for _ in range(n):
            yield self.act(pos, rot, finger, step=0.02)

    def done(self) -> bool:
        """Whether this skill's task is currently satisfied."""
        return task_done(self.data, self.task)

    @abstractmethod
    def run(self) -> Iterator[np.ndarray]:
        """Yield the skill's actions until it finishes (or gives up)."""


class KnobSkill(ScriptedSkill):
    """Turn a burner knob: grip its vertical bar from -y, turn the hand about world +y."""

    site: str = ""

    def run(self) -> Iterator[np.ndarray]:
        knob = self.data.site_xpos[self.c.model.site(self.site).id].copy()
        dx, dz = self.jitter(0.006, 2)
        grasp = knob + np.array([dx, -0.008, dz])
        p = self.pace
        pre = grasp + np.array([self.jitter(0.02), -self.pick(*p.knob_pre), self.jitter(0.02)])
        rot0 = HAND_FORWARD
        if p.knob_pitch:
            # Come in from above the bar (a turn about the finger axis): the level hand needs
            # joint 6 past its limit at the bottom knobs and a long swing of joint 1 to get there.
            rot0 = rot_axis(np.array([1.0, 0.0, 0.0]), p.knob_pitch) @ rot0
        yield from self.move(pre, rot0, FINGER_OPEN, tol=p.pre_tol, max_steps=45, step=p.pre_step)
        yield from self.move(grasp, rot0, FINGER_OPEN, tol=p.approach_tol, max_steps=20, step=p.approach_step)
        yield from self.grip(grasp, rot0, FINGER_CLOSED, n=p.close_steps)
        stop = self.pick(*p.knob_stop)  # finish this far inside the success threshold
        turn_step = self.pick(*p.knob_turn)
        angle = 0.0
        for _ in range(45):
            if task_done(self.data, self.task, margin=stop):
                break
            angle = min(angle + turn_step, 1.45)
            yield self.act(grasp, rot_y(angle) @ rot0, FINGER_CLOSED, step=0.02, max_rot=0.25)
        rot = self.c.hand_rotation()
        yield from self.grip(grasp, rot, FINGER_OPEN, n=p.open_steps)
        back = grasp + np.array([0.0, -self.pick(*p.knob_back), 0.0])
        yield from self.move(back, rot, FINGER_OPEN, tol=p.back_tol, max_steps=p.back_max, step=p.back_step)


class BottomBurnerSkill(KnobSkill):
    task = "bottom burner"
    site = "knob2_site"


class TopBurnerSkill(KnobSkill):
    task = "top burner"
    site = "knob4_site"


class LightSwitchSkill(ScriptedSkill):
    """Push the light switch lever to the left (-x) with the closed hand.

    The lever is a horizontal capsule (radius 2.1 cm) at z 2.28 turning about a vertical
    hinge: each push step corrects y and z in full (a far push target would let them drift
    and the hand ride over the lever), and a push that stalls or slides off is retried
    from behind the lever where it is now.
    """

    task = "light switch"
    attempts = 2

    def _lever_x(self) -> float:
        """World x of the lever's free end (it moves -x as the switch turns on)."""
        return float(self.data.site_xpos[self.c.model.site("light_site").id][0])

    def _switch_angle(self) -> float:
        """The switch joint angle (it turns on towards negative)."""
        return float(self.data.qpos[OBS_ELEMENT_INDICES[self.task][0]])

    def run(self) -> Iterator[np.ndarray]:
        y = 0.60 + self.jitter(0.01)
        z = 2.275 + self.jitter(0.007)
        rot = HAND_FORWARD
        lever0 = self._lever_x()
        p = self.pace
        stop = self.pick(*p.light_stop)
        push_step = self.pick(*p.light_push)
        for attempt in range(self.attempts):
            start = np.array([-0.32 + (self._lever_x() - lever0) + self.jitter(0.01), y, z])
            pre = start + np.array([self.jitter(0.02), -self.pick(*p.light_pre), self.jitter(0.02)])
            if attempt > 0:
                pre[2] = z  # come back level: the first try rode up or stalled
            yield from self.move(pre, rot, FINGER_CLOSED, tol=p.pre_tol, max_steps=45, step=p.pre_step)
            yield from self.move(start, rot, FINGER_CLOSED, tol=p.light_start_tol, max_steps=20, step=p.light_start_step)
            stall = 0
            for _ in range(30):
                if task_done(self.data, self.task, margin=stop):
                    break
                pad = self.c.pad_position()
                if abs(pad[2] - z) > 0.02 or pad[0] < -0.5 or stall > 5:
                    break  # slid off the lever or jammed: retry
                before = self._switch_angle()
                yield self.act(np.array([pad[0] - push_step, y, z]), rot, FINGER_CLOSED, step=push_step * 1.2)
                stall = stall + 1 if self._switch_angle() > before - 0.003 else 0
            if task_done(self.data, self.task, margin=0.05):
                break
            here = self.c.pad_position()
            yield from self.move(here + np.array([0.0, -0.07, 0.0]), rot, FINGER_CLOSED, tol=0.02, max_steps=8)
        here = self.c.pad_position()
        yield from self.move(
            here + np.array(p.light_back), rot, FINGER_CLOSED, tol=p.back_tol, max_steps=p.back_max, step=p.back_step
        )


class SlideCabinetSkill(ScriptedSkill):
    """Push the sliding cabinet door to the right (+x) with the closed hand."""

    task = "slide cabinet"

    #: Right hinge door angle above which the open door stands in the usual approach's way.
    door_open_angle: float = 0.3

    def run(self) -> Iterator[np.ndarray]:
        handle = self.data.site_xpos[self.c.model.site("slide_site").id].copy()
        y = 0.62 + self.jitter(0.008)
        z = handle[2] + self.jitter(0.04)
        # An open hinge door's panel stands at x ~ -0.2 in front of the slide cabinet: start
        # the push closer to the handle, and come round the door's free edge from its right.
        door_open = self._hinge_angle() > self.door_open_angle
        offset = 0.045 if door_open else 0.072
        start = np.array([handle[0] - offset + self.jitter(0.01), y, z])
        p = self.pace
        pre = start + np.array([self.jitter(0.02), -self.pick(*p.slide_pre), self.jitter(0.03)])
        rot = HAND_FORWARD
        if door_open:
            around = np.array([start[0] + 0.06, 0.36, z])
            yield from self.move(around, rot, FINGER_CLOSED, tol=0.04, max_steps=30, step=p.pre_step)
            pre[0] = max(pre[0], start[0])
        yield from self.move(pre, rot, FINGER_CLOSED, tol=p.pre_tol, max_steps=50, step=p.pre_step)
        yield from self.move(start, rot, FINGER_CLOSED, tol=p.slide_start_tol, max_steps=20, step=p.slide_start_step)
        stop = self.pick(*p.slide_stop)
        for _ in range(35):
            if task_done(self.data, self.task, margin=stop):
                break
            yield self.act(np.array([0.25, y, z]), rot, FINGER_CLOSED, step=self.pick(*p.slide_push))
        here = self.c.pad_position()
        back = here + np.array([0.0, -p.slide_back, 0.0])
        yield from self.move(back, rot, FINGER_CLOSED, tol=p.back_tol, max_steps=p.back_max, step=p.back_step)

    def _hinge_angle(self) -> float:
        """The right hinge cabinet door's angle now (0 closed)."""
        jid = self.c.model.joint("right_hinge_cabinet").id
        return float(self.data.qpos[self.c.model.jnt_qposadr[jid]])


class DoorSkill(ScriptedSkill):
    """Open a hinged door by its vertical handle: grasp, follow the arc, re-grasp on stall."""

    site: str = ""
    joint: str = ""
    #: +1 when the door opens with a growing joint angle, -1 when it opens with a shrinking one.
    direction: float = 1.0
    #: Rotation of the approach about world z (the handle's facing) at door angle 0.
    facing: float = 0.0
    #: Door angle at which to stop (randomised around it) and its span.
    open_to: tuple[float, float] = (0.0, 0.0)
    follow_steps: int = 60
    attempts: int = 3
    #: Grasp height on the handle relative to its site (higher is easier to reach).
    grasp_height: float = 0.0
    #: Tilt of the approach about the finger axis (radians), to keep the wrist off its limit.
    pitch: float = 0.0

    def _door(self) -> tuple[float, np.ndarray, np.ndarray]:
        """(angle, handle position, hinge anchor) now."""
        jid = self.c.model.joint(self.joint).id
        angle = float(self.data.qpos[self.c.model.jnt_qposadr[jid]])
        handle = self.data.site_xpos[self.c.model.site(self.site).id].copy()
        return angle, handle, self.data.xanchor[jid].copy()

    def _hand(self, angle: float) -> np.ndarray:
        """Hand frame facing the handle at door ``angle`` (pitched by ``pitch`` about the finger axis)."""
        base = rot_z(self._facing + angle) @ HAND_FORWARD
        return rot_axis(base[:, 1], self._pitch) @ base

    def _grasp_pose(self, depth: float) -> tuple[np.ndarray, np.ndarray]:
        """Pad target ``depth`` metres in front of the handle (towards the robot) and hand frame."""
        angle, handle, _ = self._door()
        rot = self._hand(angle)
        return handle - depth * rot[:, 2], rot

    def run(self) -> Iterator[np.ndarray]:
        p = self.pace
        lo, hi = p.open_to.get(self.task, self.open_to)
        target = self.pick(lo, hi)
        self._pitch = self.pitch + self.jitter(0.1)
        self._facing = self.facing + self.jitter(0.05)
        lead = self.pick(*p.door_lead.get(self.task, (0.08, 0.12)))
        dz = self.grasp_height + self.jitter(0.02)
        for attempt in range(self.attempts):
            # A re-grasp starts where the hand let go: back off only part of the way.
            scale = 1.0 if attempt == 0 else p.door_regrasp_pre
            pos, rot = self._grasp_pose(self.pick(*p.door_pre) * scale)
            pos[2] += dz
            yield from self.move(pos, rot, FINGER_OPEN, tol=p.pre_tol, max_steps=45, step=p.pre_step)
            for _ in range(20):
                pos, rot = self._grasp_pose(0.0)
                pos[2] += dz
                if np.linalg.norm(self.c.pad_position() - pos) < p.door_approach_tol:
                    break
                yield self.act(pos, rot, FINGER_OPEN, step=p.approach_step)
            for _ in range(p.close_steps):
                pos, rot = self._grasp_pose(0.0)
                pos[2] += dz
                yield self.act(pos, rot, FINGER_CLOSED, step=0.02)
            best, stall = None, 0
            for _ in range(self.follow_steps):
                angle, handle, anchor = self._door()
                if self.direction * (angle - target) >= 0:
                    break
                turn = rot_axis(np.array([0.0, 0.0, 1.0]), self.direction * lead)
                goal = anchor + turn @ (handle - anchor)
                goal[2] += dz
                rot = self._hand(angle + self.direction * lead)
                yield self.act(goal, rot, FINGER_CLOSED, step=p.door_follow_step, max_rot=0.12, rot_weight=p.door_rot_weight)
                progress = self.direction * angle
                if best is None or progress > best + 0.01:
                    best, stall = progress, 0
                else:
                    stall += 1
                _, handle, _ = self._door()
                handle[2] += dz
                if stall > p.door_stall or np.linalg.norm(self.c.pad_position() - handle) > 0.05:
                    break  # slipped: re-grasp where the door is now
            angle, _, _ = self._door()
            # A stall past the success line with some margin is good enough: the arm is
            # near the edge of its reach there and another grasp would mostly waste steps.
            if self.direction * (angle - target) >= 0 or task_done(self.data, self.task, margin=0.1):
                break
            # Re-grasp: open and back off a little before the next attempt.
            pos, rot = self._grasp_pose(0.0)
            yield from self.grip(pos, rot, FINGER_OPEN, n=2)
        pos, rot = self._grasp_pose(0.0)
        yield from self.grip(pos, rot, FINGER_OPEN, n=p.open_steps)
        back, rot = self._grasp_pose(self.pick(*p.door_back))
        yield from self.move(back, rot, FINGER_OPEN, tol=p.back_tol, max_steps=p.door_back_max, step=p.back_step)


class MicrowaveSkill(DoorSkill):
    task = "microwave"
    site = "microhandle_site"
    joint = "microwave"
    direction = -1.0
    # The door faces 0.3 rad left of +y; approaching straight (0.0) and from above (pitch)
    # keeps joints 2 and 6 off their limits for longer while the door swings open.
    facing = 0.05
    pitch = -0.7
    open_to = (-0.85, -0.7)
    follow_steps = 50
    grasp_height = 0.085


class HingeCabinetSkill(DoorSkill):
    task = "hinge cabinet"
    site = "hinge_site2"
    joint = "right_hinge_cabinet"
    direction = 1.0
    facing = 0.0
    open_to = (1.3, 1.45)
    follow_steps = 110
    # The door swings back part of the way at each re-grasp; in a chain (arm not at its
    # neutral pose) it takes up to 6 grasps (4 opened it in 82 % of mixed-plan chains, 6 in 92 %).
    attempts = 6


class KettleSkill(ScriptedSkill):
    """Carry the kettle by its top handle to the top-left burner (fingers split vertically).

    The handle's collision capsule (radius 3.2 cm) leaves only ~6 mm of clearance on each
    side between the open fingers, so the hand enters straight along +y from an aligned
    entry point with the bar centred in the finger gap, checks that the bar sits deep
    between the pads before closing, and backs off and retries when it does not (or when
    the kettle does not rise with the hand).
    """

    task = "kettle"
    attempts = 3
    #: Centre of the open finger gap in the hand's y axis (world z here; fingers are unequal).
    gap_centre = -0.001
    #: Handle depth along the approach axis (hand frame) between the pads: good grasp range.
    depth_range = (-0.01, 0.042)

    def _handle(self) -> np.ndarray:
        return self.data.site_xpos[self.c.model.site("kettle_site").id].copy()

    def _handle_in_hand(self) -> np.ndarray:
        """The handle position in the ``end_effector`` site frame."""
        sid = self.c.site_id
        rot = self.data.site_xmat[sid].reshape(3, 3)
        return rot.T @ (self._handle() - self.data.site_xpos[sid])

    def run(self) -> Iterator[np.ndarray]:
        p = self.pace
        rot = HAND_FORWARD_VERTICAL
        goal = OBS_ELEMENT_GOALS["kettle"][:3]
        kettle_idx = OBS_ELEMENT_INDICES["kettle"][:3]
        dx = self.jitter(0.02)
        # Pad past the bar centre (the bar then sits mid-pad), centred in the finger gap.
        depth = self.pick(0.0, 0.012)
        dz = -self.gap_centre + self.jitter(0.0015)
        correction = 0.0
        grasped = False
        for attempt in range(self.attempts):
            handle = self._handle()
            grasp = handle + np.array([dx, depth, dz + correction])
            entry = grasp + np.array([0.0, -self.pick(*p.kettle_entry), 0.0])
            if attempt == 0:
                pre = entry + np.array([self.jitter(0.02), -self.pick(*p.kettle_pre), self.jitter(0.03)])
                yield from self.move(pre, rot, FINGER_OPEN, tol=p.pre_tol, max_steps=45, step=p.pre_step)
            yield from self.move(entry, rot, FINGER_OPEN, tol=0.008, max_steps=20, step=0.03, rot_tol=0.08)
            for _ in range(16):
                loc = self._handle_in_hand()
                if loc[2] < self.depth_range[1] - 0.01 and abs(loc[1] - self.gap_centre) < 0.005:
                    break  # the bar sits mid-pad already
                yield self.act(grasp, rot, FINGER_OPEN, step=0.02)
            loc = self._handle_in_hand()
            lateral = loc[1] - self.gap_centre
            # Loose on purpose (action noise jitters the hand by a few mm): a bad grasp
            # still shows up in the lift check below.
            if self.depth_range[0] < loc[2] < self.depth_range[1] and abs(lateral) < 0.008:
                yield from self.grip(grasp, rot, FINGER_CLOSED, n=p.kettle_grip_steps)
                body0 = self.data.qpos[kettle_idx].copy()
                lift = self.pick(*p.kettle_lift)
                up = grasp + np.array([0.0, 0.0, lift])
                yield from self.move(up, rot, FINGER_CLOSED, tol=0.015, max_steps=6, step=0.02)
                # Held: the kettle rose with the hand (a slipped one stays on the stove).
                if self.data.qpos[kettle_idx][2] - body0[2] > 0.5 * (self.c.pad_position()[2] - grasp[2]) - 0.005:
                    grasped = True
                    yield from self.move(up, rot, FINGER_CLOSED, tol=0.015, max_steps=p.kettle_lift_max, step=0.025)
                    break
                yield from self.grip(self.c.pad_position(), rot, FINGER_OPEN, n=3)
            else:
                # Centre the bar for the next try (hand y is world z here).
                correction += float(np.clip(lateral, -0.01, 0.01))
            back = self.c.pad_position() + np.array([0.0, -0.06, 0.0])
            yield from self.move(back, rot, FINGER_OPEN, tol=0.015, max_steps=8, step=0.03)
        if not grasped:
            return
        # Carry so that the kettle body (the handle minus its offset) lands on the goal.
        offset = grasp - body0
        # The kettle hangs back behind the hand while it is carried forward: aim a little past.
        dest = goal + offset + np.array([self.jitter(0.02), 0.04 + self.jitter(0.02), 0.0])
        carry = dest + np.array([0.0, 0.0, lift])
        carry_step = self.pick(*p.kettle_carry_step)
        yield from self.move(carry, rot, FINGER_CLOSED, tol=p.kettle_carry_tol, max_steps=35, step=carry_step)
        low = dest + np.array([0, 0, 0.01])
        yield from self.move(low, rot, FINGER_CLOSED, tol=p.kettle_lower_tol, max_steps=15, step=p.kettle_lower_step)
        yield from self.grip(self.c.pad_position(), rot, FINGER_OPEN, n=p.kettle_release_steps)
        # Slide off the bar with it centred in the open gap: the released kettle rests on
        # the lower finger, and backing straight out would drag it along by friction.
        for _ in range(12):
            loc = self._handle_in_hand()
            if loc[2] > 0.075:
                break
            pad = self.c.pad_position()
            target = pad + np.array([0.0, -0.02, float(np.clip(loc[1] - self.gap_centre, -0.01, 0.01))])
            yield self.act(target, rot, FINGER_OPEN, step=0.025)
        # Back straight out from under the knob panel before anything else (the next skill
        # starts from here, and a diagonal path would catch the panel's underside).
        back = self.c.pad_position() + np.array([0.0, -self.pick(*p.kettle_back), 0.0])
        back[1] = min(back[1], p.kettle_back_y)
        yield from self.move(back, rot, FINGER_OPEN, tol=0.03, max_steps=14, step=p.kettle_back_step)
        clear = back + np.array([self.jitter(0.05), -0.03, self.pick(*p.kettle_clear)])
        yield from self.move(
            clear,
            HAND_FORWARD,
            FINGER_OPEN,
            tol=p.kettle_clear_tol,
            max_steps=p.kettle_clear_max,
            step=p.kettle_clear_step,
            rot_tol=0.3,
        )


SKILLS: dict[str, type[ScriptedSkill]] = {
    "microwave": MicrowaveSkill,
    "kettle": KettleSkill,
    "bottom burner": BottomBurnerSkill,
    "top burner": TopBurnerSkill,
    "light switch": LightSwitchSkill,
    "slide cabinet": SlideCabinetSkill,
    "hinge cabinet": HingeCabinetSkill,
}


def make_skill(
    task: str,
    controller: CartesianController,
    rng: np.random.Generator | None = None,
    speed: float = 1.0,
    randomize: bool = True,
    pace: SkillPace | str | None = None,
) -> ScriptedSkill:
    """The scripted skill for ``task`` bound to ``controller``, with the timing ``pace``."""
    if task not in SKILLS:
        raise HeliosError(f"no scripted skill for task {task!r}; valid tasks are: {', '.join(SKILLS)}")
    return SKILLS[task](controller, rng=rng, speed=speed, randomize=randomize, pace=pace)


#: Scripts paced to fit the env's own 280-step episodes (``helios/kitchen-scripted-v2``):
#: shorter approaches and back-offs, looser tolerances where the grasp allows, fewer settle
#: steps, and joints pushed just past the env's done threshold instead of far beyond it.
PACE_V2 = replace(
    PACE_V1,
    name="v2",
    step_budget={
        "microwave": 130,
        "kettle": 170,
        "bottom burner": 90,
        "top burner": 90,
        "light switch": 100,
        "slide cabinet": 80,
        "hinge cabinet": 320,
    },
    typical_steps={
        "microwave": 60,
        "kettle": 95,
        "bottom burner": 40,
        "top burner": 40,
        "light switch": 40,
        "slide cabinet": 45,
        "hinge cabinet": 150,
    },
    pre_tol=0.04,
    approach_step=0.04,
    approach_tol=0.012,
    close_steps=4,
    open_steps=2,
    back_step=0.06,
    back_max=6,
    knob_pre=(0.05, 0.09),
    knob_stop=(0.03, 0.08),
    knob_turn=(0.15, 0.22),
    knob_back=(0.05, 0.08),
    knob_pitch=-0.25,
    light_pre=(0.06, 0.10),
    light_start_step=0.04,
    light_start_tol=0.015,
    light_stop=(0.03, 0.08),
    light_push=(0.03, 0.04),
    light_back=(0.02, -0.07, 0.0),
    slide_pre=(0.06, 0.10),
    slide_start_step=0.04,
    slide_start_tol=0.015,
    slide_stop=(0.02, 0.06),
    slide_push=(0.03, 0.045),
    slide_back=0.07,
    door_pre=(0.06, 0.10),
    door_approach_tol=0.015,
    door_follow_step=0.04,
    door_back=(0.05, 0.08),
    door_back_max=6,
    door_stall=4,
    door_regrasp_pre=1.0,
    # Aiming further ahead pulls the microwave door open in one go (0.1 stalls at ~-0.38 and re-grasps).
    door_lead={"microwave": (0.18, 0.24)},
    open_to={"microwave": (-0.58, -0.5), "hinge cabinet": (1.22, 1.32)},
    kettle_pre=(0.03, 0.06),
    kettle_entry=(0.04, 0.05),
    kettle_grip_steps=4,
    kettle_lift=(0.07, 0.10),
    kettle_lift_max=0,
    kettle_carry_step=(0.04, 0.055),
    kettle_carry_tol=0.03,
    kettle_lower_step=0.04,
    kettle_lower_tol=0.02,
    kettle_release_steps=3,
    kettle_back=(0.12, 0.16),
    kettle_back_y=0.5,
    kettle_back_step=0.07,
    kettle_clear=(0.05, 0.10),
    kettle_clear_step=0.07,
    kettle_clear_tol=0.06,
    kettle_clear_max=4,
)

#: Every named pace; the dataset versions map onto these in ``sb3_helios.data.kitchen_collect``.
PACES: dict[str, SkillPace] = {"v1": PACE_V1, "v2": PACE_V2}
DEFAULT_PACE = "v2"
#: Time-outs and typical lengths of the default pace (the chain planner uses the pace's own).
SKILL_STEP_BUDGET: Mapping[str, int] = PACES[DEFAULT_PACE].step_budget
SKILL_TYPICAL_STEPS: Mapping[str, int] = PACES[DEFAULT_PACE].typical_steps


def get_pace(pace: SkillPace | str | None = None) -> SkillPace:
    """The :class:`SkillPace` named ``pace`` (``None``: the default, a pace: itself)."""
    if isinstance(pace, SkillPace):
        return pace
    name = DEFAULT_PACE if pace is None else str(pace)
    if name not in PACES:
        raise HeliosError(f"unknown script pace {name!r}; valid paces are: {', '.join(PACES)}")
    return PACES[name]
