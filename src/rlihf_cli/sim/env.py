"""The pick-and-place task as a gymnasium environment (``rlihf/ClutteredPickPlace-v0``).

Wraps the robosuite scene itself rather than robosuite's ``GymWrapper``: robosuite runs
with ``ignore_done=True``, the episode ends with ``terminated=True`` when the can rests in
the goal (a true terminal state for SAC's bootstrapping) and with ``truncated=True`` at
the horizon (gymnasium's ``TimeLimit``); observations are float32 under a float32 space.
Each step measures a :class:`TaskState` once; the rewards, the observer and the metrics
all read that state, and ``info`` carries it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import gymnasium as gym
import numpy as np

from rlihf_cli.migrate import migrate_task
from rlihf_cli.sim.path import IdealPath, PathConfig, clearances, ideal_path
from rlihf_cli.sim.state import TaskState
from rlihf_cli.sim.rewards import DENSE_ONLY_FIELDS, REWARD_MODES, RewardConfig, task_rewards
from rlihf_cli.sim.scene import TABLE_TOP, ObstaclePlacement, SceneConfig, geoms_bounds, make_task, obstacle_boxes

ENV_ID = "rlihf/ClutteredPickPlace-v0"
_ROBOT, _OTHER = -1, -2


@dataclass(frozen=True)
class TaskConfig:
    """Everything that defines the task; recorded in the config of every artefact made in it."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    path: PathConfig = field(default_factory=PathConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    rest_tolerance: float = 0.01
    """The can rests when its lowest point is within this height of the table top (metres)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TaskConfig":
        """The config back from its JSON form (as recorded in an artefact's manifest)."""
        data = migrate_task(data)
        scene = dict(data["scene"])
        scene["obstacles"] = tuple(ObstaclePlacement(**o) for o in scene["obstacles"])
        for name in ("can_xy", "goal_xy"):
            scene[name] = tuple(scene[name])
        rewards = dict(data["rewards"])
        rewards["reach_scales"] = tuple(rewards["reach_scales"])
        return cls(
            scene=SceneConfig(**scene), path=PathConfig(**data["path"]), rewards=RewardConfig(**rewards),
            rest_tolerance=data["rest_tolerance"],
        )


class ClutteredPickPlaceEnv(gym.Env):
    """Kinova Gen2 (robosuite ``Jaco``) carries the red can past four obstacles to the goal disc."""

    metadata = {"render_modes": []}

    def __init__(self, config: TaskConfig | None = None, reward: str = "dense"):
        if reward not in REWARD_MODES:
            raise ValueError(f"reward must be one of {', '.join(REWARD_MODES)}, not {reward!r}")
        self.config = config or TaskConfig()
        self.reward_mode = reward
        self.task = make_task(self.config.scene)
        self.task.reset()
        self.boxes = obstacle_boxes(self.task)
        self.obstacle_names = [b.name for b in self.boxes]
        self._obstacle_centres = np.array([b.centre for b in self.boxes])
        self._goal = np.array([*self.config.scene.goal_xy, TABLE_TOP])
        gripper = self.task.robots[0].gripper["right"]
        groups = gripper.important_geoms
        self._finger_groups = [groups["left_finger"] + groups["left_fingerpad"], groups["right_finger"] + groups["right_fingerpad"]]
        model = self.task.sim.model
        # Who owns each geom: _ROBOT, an obstacle's index, or _OTHER (one table lookup per contact).
        self._geom_owner = np.full(model.ngeom, _OTHER, dtype=np.int64)
        for name in set(self.task.robots[0].robot_model.contact_geoms) | set(gripper.contact_geoms):
            self._geom_owner[model.geom_name2id(name)] = _ROBOT
        for i, obstacle in enumerate(self.task.obstacle_models):
            for name in obstacle.contact_geoms:
                self._geom_owner[model.geom_name2id(name)] = i
        lo, hi = geoms_bounds(self.task.sim, self.task.can.contact_geoms)
        self.can_radius = float((hi[0] - lo[0]) / 2)
        self.can_half_height = float((hi[2] - lo[2]) / 2)
        low, high = self.task.action_spec
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.path: IdealPath | None = None
        self.state: TaskState | None = None
        self._robot_obs: dict | None = None
        self._prepare_episode()
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=self._observation().shape, dtype=np.float32)

    # -- episode ---------------------------------------------------------------------------

    def _prepare_episode(self, can_xy: np.ndarray | None = None) -> None:
        scene = self.config.scene
        self.task.can_start_xy = np.asarray(scene.can_xy if can_xy is None else can_xy, dtype=float)
        self._robot_obs = self.task.reset()
        eef = self._robot_obs["robot0_eef_pos"]
        self.path = ideal_path(eef, self.task.can_start_xy, scene.goal_xy, self.boxes, self.config.path)
        self.state = self._measure(step=0)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        jitter = self.config.scene.can_jitter
        offset = self.np_random.uniform(-jitter, jitter, size=2) if jitter > 0 else np.zeros(2)
        self._prepare_episode(np.asarray(self.config.scene.can_xy) + offset)
        return self._observation(), self.state.info(self.obstacle_names)

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        previous = self.state
        self._robot_obs, _, _, _ = self.task.step(action)
        self.state = self._measure(step=previous.step + 1)
        rewards = task_rewards(previous, self.state, self.path, self.config.rewards)
        info = self.state.info(self.obstacle_names)
        info["rewards"] = rewards
        return self._observation(), float(rewards[self.reward_mode]), self.state.success, False, info

    # -- measurement -----------------------------------------------------------------------

    def _robot_contacts(self) -> np.ndarray:
        data = self.task.sim.data._data
        n = data.ncon
        a, b = self._geom_owner[data.contact.geom1[:n]], self._geom_owner[data.contact.geom2[:n]]
        touched = np.concatenate([b[(a == _ROBOT) & (b >= 0)], a[(b == _ROBOT) & (a >= 0)]])
        touching = np.zeros(len(self.boxes), dtype=bool)
        touching[touched] = True
        return touching

    def _measure(self, step: int) -> TaskState:
        task = self.task
        eef = np.array(self._robot_obs["robot0_eef_pos"], dtype=float)
        can = np.array(task.sim.data.body_xpos[task.can_body_id], dtype=float)
        grasped = bool(task._check_grasp(gripper=self._finger_groups, object_geoms=task.can))
        held_can = can if grasped else None
        gaps = clearances(eef, self.boxes, self.config.path, held_can, self.can_radius, self.can_half_height)
        resting = can[2] - self.can_half_height <= TABLE_TOP + self.config.rest_tolerance
        in_goal = np.linalg.norm(can[:2] - self._goal[:2]) <= self.config.scene.goal_radius
        progress, deviation, next_waypoint = self.path.locate(eef, grasped)
        return TaskState(
            step=step,
            eef=eef,
            can=can,
            grasped=grasped,
            contacts=self._robot_contacts(),
            clearances=gaps,
            success=bool(resting and in_goal),
            progress=progress,
            deviation=deviation,
            next_waypoint=next_waypoint,
        )

    def _observation(self) -> np.ndarray:
        """Robot proprioception, then can, goal, obstacles and next waypoint relative to the gripper."""
        s = self.state
        parts = [
            self._robot_obs["robot0_proprio-state"],
            s.can,
            s.can - s.eef,
            self._goal - s.eef,
            self._goal - s.can,
            (self._obstacle_centres - s.eef).ravel(),
            s.next_waypoint - s.eef,
            [float(s.grasped)],
        ]
        # + 0 turns -0.0 into 0.0: the sign of some zero readings at reset differs between processes,
        # and observations must be equal byte for byte for a resumed run to equal an uninterrupted one.
        return np.concatenate(parts).astype(np.float32) + np.float32(0.0)

    def close(self):
        self.task.close()


def evaluation_task(recorded: dict) -> TaskConfig:
    """The task an artefact's recorded task dict is evaluated in, in one canonical form.

    Fields that older records leave out are filled in as those runs used them, and the dense
    reward's shaping is set to its defaults: evaluation scores the unified reward, which does
    not read it. So a sparse, a dense and an RLIHF policy of one scene share one evaluation
    task, and a reference evaluated in it has one key whichever of them it was taken from.
    """
    task = TaskConfig.from_dict(recorded)
    defaults = RewardConfig()
    return replace(task, rewards=replace(task.rewards, **{name: getattr(defaults, name) for name in DENSE_ONLY_FIELDS}))


def make_env(config: TaskConfig | None = None, reward: str = "dense") -> gym.Env:
    """The environment with the horizon as gymnasium's time limit (``truncated``)."""
    config = config or TaskConfig()
    return gym.wrappers.TimeLimit(ClutteredPickPlaceEnv(config, reward), max_episode_steps=config.scene.horizon)


def register() -> None:
    """Register ``rlihf/ClutteredPickPlace-v0`` with gymnasium (idempotent; ``import rlihf_cli`` calls it)."""
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point=f"{__name__}:ClutteredPickPlaceEnv", max_episode_steps=SceneConfig().horizon)
