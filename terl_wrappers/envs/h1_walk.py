"""HumanoidBench's H1 Walk task (``h1-walk-v0``) on MuJoCo Menagerie's Unitree H1, Gymnasium 1.x.

The robot is Menagerie's ``unitree_h1`` (``h1.xml``: H1 without hands, 19 hinge joints), found
through the ``mujoco-menagerie`` package (:func:`mujoco_menagerie.get`), which downloads it on
first use or reads it from a Menagerie checkout named by ``MENAGERIE_ROOT``. The model is then
edited in code with :class:`mujoco.MjSpec` into HumanoidBench's task model: Menagerie's torque
motors become position actuators with HumanoidBench's gains and force limits, control range =
joint range (hip pitch widened to ``[-3.14, 2.53]``), a ``head`` site 0.7 m above the torso link
origin, a ``subtreelinvel`` sensor on the pelvis, a floor, lights and a ``home`` keyframe.

Collision geometry: Menagerie's primitives (capsules, cylinders, spheres and a box; the meshes
only draw). HumanoidBench's own H1 collides with convex meshes, so returns obtained here are
"H1 Walk on the Menagerie model", not directly comparable with HumanoidBench's numbers. Joint
damping (1) and armature (0.1) are Menagerie's, and the solver settings are MuJoCo's defaults.

After the 10 physics steps of a control step the env calls :func:`mujoco.mj_forward`, so the
observation and every reward term describe the same (new) state; this does not change the
physics (the next ``mj_step`` recomputes the same quantities).

Importing this module through the package (``terl_wrappers.envs``) selects ``MUJOCO_GL=egl`` on a
machine without a display, before MuJoCo is imported.
"""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import mujoco
import numpy as np
from dm_control.utils.rewards import tolerance
from gymnasium import spaces

#: Gymnasium id under which :mod:`terl_wrappers.envs` registers :class:`H1WalkEnv`.
ENV_ID = "terl/H1Walk-v0"
#: Menagerie's name of the robot, and the entry point (XML) used.
MENAGERIE_ROBOT = "unitree_h1"
MENAGERIE_ENTRY = "h1"

#: Physics time step (s), physics steps per control step, control steps per episode.
TIMESTEP = 0.002
FRAME_SKIP = 10
MAX_EPISODE_STEPS = 1000

#: Reset pose: root position and quaternion (w, x, y, z), then the 19 joints in model order
#: (left leg: hip yaw, roll, pitch, knee, ankle; right leg; torso; left arm: shoulder pitch,
#: roll, yaw, elbow; right arm).
KEYFRAME_QPOS = np.array(
    [
        *(0.0, 0.0, 0.98, 1.0, 0.0, 0.0, 0.0),
        *(0.0, 0.0, -0.4, 0.8, -0.4),
        *(0.0, 0.0, -0.4, 0.8, -0.4),
        0.0,
        *(0.0, 0.0, 0.0, 0.0),
        *(0.0, 0.0, 0.0, 0.0),
    ]
)
#: Half-width of the uniform noise added to every qpos entry at reset.
RESET_NOISE_SCALE = 0.01
#: Name of the keyframe the env adds (qpos = :data:`KEYFRAME_QPOS`, ctrl holds that pose).
KEYFRAME_NAME = "home"

_LEG = ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle")
_ARM = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow")
#: The 19 actuated joints, in model order (also the order of ``qpos[7:]`` and of the action).
ACTUATED_JOINTS: tuple[str, ...] = (
    *(f"left_{j}" for j in _LEG),
    *(f"right_{j}" for j in _LEG),
    "torso",
    *(f"left_{j}" for j in _ARM),
    *(f"right_{j}" for j in _ARM),
)
#: ``(kp, kv, force limit)`` of the position actuators, by joint name without ``left_``/``right_``.
ACTUATOR_GAINS: dict[str, tuple[float, float, float]] = {
    "hip_yaw": (200.0, 5.0, 200.0),
    "hip_roll": (200.0, 5.0, 200.0),
    "hip_pitch": (200.0, 5.0, 200.0),
    "knee": (300.0, 6.0, 300.0),
    "ankle": (40.0, 2.0, 40.0),
    "torso": (300.0, 6.0, 200.0),
    "shoulder_pitch": (100.0, 2.0, 40.0),
    "shoulder_roll": (100.0, 2.0, 40.0),
    "shoulder_yaw": (100.0, 2.0, 18.0),
    "elbow": (100.0, 2.0, 18.0),
}
#: HumanoidBench's hip pitch range (joint range and control range), in radians.
HIP_PITCH_RANGE = (-3.14, 2.53)

#: Height of the ``head`` site above the torso link origin (m).
HEAD_OFFSET = 0.7
#: Reward targets: head height to count as standing (m), forward speed to count as walking (m/s).
STAND_HEIGHT = 1.65
WALK_SPEED = 1.0
#: The episode terminates when the pelvis (root) height ``qpos[2]`` drops below this (m).
TERMINATION_HEIGHT = 0.2

HEAD_SITE = "head"
TORSO_BODY = "torso_link"
ROOT_BODY = "pelvis"
COM_VELOCITY_SENSOR = "pelvis_subtreelinvel"

_MODEL_HELP = (
    "Get it by installing the `mujoco-menagerie` package (`pip install terl-wrappers` installs "
    "it) on a machine with network access, where it downloads the model on first use, or set "
    "MENAGERIE_ROOT to a MuJoCo Menagerie checkout (a folder holding unitree_h1/h1.xml)."
)


class H1ModelUnavailableError(RuntimeError):
    """Menagerie's Unitree H1 model could not be found, downloaded or parsed."""


def load_menagerie_h1() -> mujoco.MjSpec:
    """Parse Menagerie's ``unitree_h1/h1.xml``, unedited, through the ``mujoco-menagerie`` API.

    Returns:
        The robot's spec (torque motors, no floor).

    Raises:
        H1ModelUnavailableError: If ``mujoco-menagerie`` is not installed, the model is not under
            ``MENAGERIE_ROOT``, cannot be downloaded, or does not parse. The message says how to
            get it.
    """
    try:
        import mujoco_menagerie
    except ImportError as err:
        raise H1ModelUnavailableError(
            f"The `mujoco-menagerie` package is not installed ({err}). {_MODEL_HELP}"
        ) from err
    try:
        return mujoco_menagerie.get(MENAGERIE_ROBOT).spec(MENAGERIE_ENTRY)
    except (mujoco_menagerie.MenagerieError, OSError, ValueError) as err:
        raise H1ModelUnavailableError(
            f"Menagerie's {MENAGERIE_ROBOT!r} model is unavailable: {err}. {_MODEL_HELP}"
        ) from err


def _check_size(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def h1_walk_spec(width: int = 480, height: int = 480) -> mujoco.MjSpec:
    """Menagerie's H1 edited into HumanoidBench's H1 Walk model (see the module docstring).

    Args:
        width: Largest render width the model's offscreen buffer must hold.
        height: Largest render height the model's offscreen buffer must hold.

    Returns:
        An uncompiled spec; ``h1_walk_spec().compile()`` gives the env's ``mujoco.MjModel``.

    Raises:
        H1ModelUnavailableError: If the Menagerie model is unavailable.
        ValueError: If ``width``/``height`` are not positive ints, or the Menagerie model does not
            have the 19 joint motors this task expects.

    Example:
        >>> model = h1_walk_spec().compile()
        >>> model.nq, model.nv, model.nu, model.opt.timestep
        (26, 25, 19, 0.002)
        >>> [float(x) for x in model.actuator("left_knee").ctrlrange]
        [-0.26, 2.05]
    """
    width, height = _check_size("width", width), _check_size("height", height)
    spec = load_menagerie_h1()
    spec.option.timestep = TIMESTEP

    joints = tuple(j.name for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE)
    targets = tuple(act.target for act in spec.actuators)
    if joints != ACTUATED_JOINTS or targets != ACTUATED_JOINTS:
        raise ValueError(
            f"unexpected Menagerie H1 model: hinge joints {joints} and actuator targets "
            f"{targets}, expected both to be {ACTUATED_JOINTS}"
        )
    for act in spec.actuators:
        joint = spec.joint(act.target)
        group = act.target.removeprefix("left_").removeprefix("right_")
        kp, kv, force_limit = ACTUATOR_GAINS[group]
        if group == "hip_pitch":
            joint.range = HIP_PITCH_RANGE
        act.set_to_position(kp=kp, kv=kv)
        act.ctrlrange = joint.range
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-force_limit, force_limit]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE

    spec.body(TORSO_BODY).add_site(name=HEAD_SITE, pos=[0.0, 0.0, HEAD_OFFSET], group=5)
    spec.add_sensor(
        name=COM_VELOCITY_SENSOR,
        type=mujoco.mjtSensor.mjSENS_SUBTREELINVEL,
        objtype=mujoco.mjtObj.mjOBJ_BODY,
        objname=ROOT_BODY,
    )
    if not any(geom.type == mujoco.mjtGeom.mjGEOM_PLANE for geom in spec.geoms):
        _add_floor_and_sky(spec)

    joint_qpos = KEYFRAME_QPOS[7:]
    spec.add_key(name=KEYFRAME_NAME, qpos=KEYFRAME_QPOS.tolist(), ctrl=joint_qpos.tolist())

    spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, width)
    spec.visual.global_.offheight = max(spec.visual.global_.offheight, height)
    return spec


def _add_floor_and_sky(spec: mujoco.MjSpec) -> None:
    """A checkered floor plane, a gradient sky, a light from above and a soft headlight."""
    spec.add_texture(
        name="skybox",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.3, 0.5, 0.7],
        rgb2=[0.0, 0.0, 0.0],
        width=512,
        height=3072,
    )
    spec.add_texture(
        name="floor",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        mark=mujoco.mjtMark.mjMARK_EDGE,
        rgb1=[0.2, 0.3, 0.4],
        rgb2=[0.1, 0.2, 0.3],
        markrgb=[0.8, 0.8, 0.8],
        width=300,
        height=300,
    )
    material = spec.add_material(name="floor", texrepeat=[5.0, 5.0], texuniform=True)
    material.reflectance = 0.2
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor"
    spec.worldbody.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05], material="floor"
    )
    spec.worldbody.add_light(
        name="sun",
        pos=[0.0, 0.0, 3.5],
        dir=[0.0, 0.0, -1.0],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
    )
    spec.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    spec.visual.headlight.ambient = [0.3, 0.3, 0.3]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]


class H1WalkEnv(gym.Env[np.ndarray, np.ndarray], gym.utils.EzPickle):
    """HumanoidBench's H1 Walk: keep the head above 1.65 m and walk forward (+x) at >= 1 m/s.

    The Unitree H1 (Menagerie's model, position-controlled as in HumanoidBench; see the module
    docstring) starts from the ``home`` keyframe plus uniform noise of +-0.01 on every ``qpos``
    entry (the root quaternion is then renormalized), velocities zero.

    - Observation: ``qpos`` (26) ++ ``qvel`` (25), float64, shape ``(51,)``.
    - Action: ``Box(-1, 1, (19,), float32)``, mapped linearly onto each position actuator's
      control range (the joint range), i.e. joint position targets; out-of-range actions are
      clipped to ``[-1, 1]``.
    - Control step: 10 physics steps of 0.002 s (``dt = 0.02``); the registered id
      ``terl/H1Walk-v0`` truncates at 1000 steps (constructed directly, there is no time limit).
    - Reward, all terms from :func:`dm_control.utils.rewards.tolerance`:
      ``small_control * standing * upright * move`` with
      ``standing = tol(head_height, (1.65, inf), margin=1.65/4)``,
      ``upright = tol(torso_upright, (0.9, inf), margin=1.9, sigmoid="linear", value_at_margin=0)``,
      ``small_control = (4 + mean(tol(actuator_force, margin=10, sigmoid="quadratic",
      value_at_margin=0))) / 5``,
      ``move = (5 * tol(com_velocity_x, (1, inf), margin=1, sigmoid="linear",
      value_at_margin=0) + 1) / 6``.
      ``head_height`` is the z of the ``head`` site, ``torso_upright`` the z component of the
      torso link's z axis, ``com_velocity_x`` the x linear velocity of the pelvis subtree's
      center of mass (a ``subtreelinvel`` sensor).
    - Termination: pelvis height ``qpos[2] < 0.2``.

    ``info`` of ``reset`` and ``step`` holds every term: ``"standing"``, ``"upright"``,
    ``"small_control"``, ``"move"`` (the factors, ``small_control`` and ``move`` after their
    affine maps) and ``"head_height"``, ``"torso_upright"``, ``"com_velocity_x"`` (the measured
    quantities). At reset the control holds the keyframe joint positions.

    ``model`` and ``data`` are public (``mujoco.MjModel`` / ``mujoco.MjData``, as in Gymnasium's
    ``MujocoEnv``), so perturbations may edit e.g. ``env.unwrapped.model.body_mass`` in place.

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (a tracking camera looking at the robot from the
            front-left; adjust it through :attr:`camera`).
        width: Width of rendered frames, in pixels.
        height: Height of rendered frames, in pixels.

    Raises:
        H1ModelUnavailableError: If Menagerie's H1 model is unavailable (the message says how to
            get it).
        ValueError: If ``render_mode`` is not supported or ``width``/``height`` are not positive
            ints.

    Example:
        >>> import gymnasium as gym
        >>> import terl_wrappers.envs  # registers terl/H1Walk-v0
        >>> env = gym.make("terl/H1Walk-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, obs.dtype, env.action_space.shape
        ((51,), dtype('float64'), (19,))
        >>> round(info["standing"], 2), round(info["upright"], 2)
        (1.0, 1.0)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> parts = ("small_control", "standing", "upright", "move")
        >>> math.isclose(reward, math.prod(info[k] for k in parts))
        True
        >>> env.close()
    """

    metadata = {  # noqa: RUF012 (Gymnasium's convention: a plain class attribute)
        "render_modes": ["rgb_array"],
        "render_fps": round(1.0 / (TIMESTEP * FRAME_SKIP)),
    }

    def __init__(self, render_mode: str | None = None, width: int = 480, height: int = 480) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.width = _check_size("width", width)
        self.height = _check_size("height", height)
        gym.utils.EzPickle.__init__(self, render_mode=render_mode, width=width, height=height)
        self.render_mode = render_mode

        self.model: mujoco.MjModel = h1_walk_spec(self.width, self.height).compile()
        self.data: mujoco.MjData = mujoco.MjData(self.model)
        self.frame_skip = FRAME_SKIP

        self._key_id = self.model.key(KEYFRAME_NAME).id
        self._head_id = self.model.site(HEAD_SITE).id
        self._torso_id = self.model.body(TORSO_BODY).id
        self._com_velocity_adr = int(self.model.sensor(COM_VELOCITY_SENSOR).adr[0])

        ctrl_range = self.model.actuator_ctrlrange.copy()
        self._ctrl_low = ctrl_range[:, 0]
        self._ctrl_half_span = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.model.nu,), dtype=np.float32)
        obs_dim = self.model.nq + self.model.nv
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float64)

        #: Free camera used by :meth:`render`: tracks the pelvis from the front-left.
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.camera.trackbodyid = self.model.body(ROOT_BODY).id
        self.camera.distance = 3.6
        self.camera.azimuth = 150.0
        self.camera.elevation = -12.0
        self._renderer: mujoco.Renderer | None = None

    @property
    def dt(self) -> float:
        """Duration of one control step (s)."""
        return float(self.model.opt.timestep) * self.frame_skip

    def action_to_ctrl(self, action: np.ndarray) -> np.ndarray:
        """Map actions in ``[-1, 1]`` (clipped) linearly onto the actuators' control ranges."""
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return self._ctrl_low + (action + 1.0) * self._ctrl_half_span

    def ctrl_to_action(self, ctrl: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`action_to_ctrl`: the float32 action whose targets are ``ctrl``."""
        action = (np.asarray(ctrl, dtype=np.float64) - self._ctrl_low) / self._ctrl_half_span - 1.0
        return action.astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, float]]:
        """Reset to the keyframe plus uniform qpos noise of +-0.01 (seeded by ``seed``)."""
        super().reset(seed=seed, options=options)
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._key_id)
        self.data.qpos[:] += self.np_random.uniform(
            -RESET_NOISE_SCALE, RESET_NOISE_SCALE, size=self.model.nq
        )
        mujoco.mj_normalizeQuat(self.model, self.data.qpos)
        mujoco.mj_forward(self.model, self.data)
        return self._observation(), self._reward_terms()[1]

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, float]]:
        """Set the joint targets from ``action``, advance 10 physics steps, score the new state.

        Raises:
            ValueError: If ``action`` does not have shape ``(19,)`` or is not finite.
        """
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape}, got {action.shape}"
            )
        if not np.isfinite(action).all():
            raise ValueError(f"action must be finite, got {action}")
        self.data.ctrl[:] = self.action_to_ctrl(action)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        mujoco.mj_forward(self.model, self.data)
        reward, info = self._reward_terms()
        terminated = bool(self.data.qpos[2] < TERMINATION_HEIGHT)
        return self._observation(), reward, terminated, False, info

    def _observation(self) -> np.ndarray:
        return np.concatenate((self.data.qpos, self.data.qvel))

    def _reward_terms(self) -> tuple[float, dict[str, float]]:
        data = self.data
        head_height = float(data.site_xpos[self._head_id, 2])
        torso_upright = float(data.xmat[self._torso_id, 8])
        com_velocity_x = float(data.sensordata[self._com_velocity_adr])
        standing = float(
            tolerance(head_height, bounds=(STAND_HEIGHT, math.inf), margin=STAND_HEIGHT / 4)
        )
        upright = float(
            tolerance(
                torso_upright,
                bounds=(0.9, math.inf),
                sigmoid="linear",
                margin=1.9,
                value_at_margin=0.0,
            )
        )
        control = tolerance(
            data.actuator_force, margin=10.0, value_at_margin=0.0, sigmoid="quadratic"
        )
        small_control = (4.0 + float(np.mean(control))) / 5.0
        walking = tolerance(
            com_velocity_x,
            bounds=(WALK_SPEED, math.inf),
            margin=WALK_SPEED,
            value_at_margin=0.0,
            sigmoid="linear",
        )
        move = (5.0 * float(walking) + 1.0) / 6.0
        reward = small_control * standing * upright * move
        info = {
            "standing": standing,
            "upright": upright,
            "small_control": small_control,
            "move": move,
            "head_height": head_height,
            "torso_upright": torso_upright,
            "com_velocity_x": com_velocity_x,
        }
        return reward, info

    def render(self) -> np.ndarray | None:
        """An ``(height, width, 3)`` uint8 frame from :attr:`camera` (``render_mode="rgb_array"``).

        Returns ``None`` (with a warning) when the env was made without a render mode.
        """
        if self.render_mode is None:
            gym.logger.warn(
                "H1WalkEnv.render() was called without a render mode; "
                'make the env with render_mode="rgb_array".'
            )
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=self.height, width=self.width)
        self._renderer.update_scene(self.data, camera=self.camera)
        return self._renderer.render()

    def close(self) -> None:
        """Release the renderer, if one was made."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
