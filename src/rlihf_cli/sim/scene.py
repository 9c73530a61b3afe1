"""The cluttered pick-and-place scene of the thesis (Fig. 3) as a robosuite task.

Derived from robosuite's ``Lift``: the same table and Kinova Gen2 (``Jaco``) arm, but the
cube is replaced by the red can, four of robosuite's own object models stand as fixed
obstacles (lemon, cereal box, bottle, bread) next to the straight line from the can to
the goal, and the goal is a visual gray disc on the right of the table. The layout is a
:class:`SceneConfig`; every number that defines the task is in it and goes into the key
of every artefact made in the scene.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rlihf_cli.sim.geometry import Box
from rlihf_cli.sim.robosuite_quiet import robosuite

TABLE_TOP = 0.8
"""Height of the table surface in robosuite's Lift arena (metres)."""

ACTION_MODES = ("position", "pose")
"""``position``: OSC_POSITION arm, 3-D displacement + gripper (4 dims); ``pose``: OSC_POSE, 7 dims."""


@dataclass(frozen=True)
class ObstaclePlacement:
    model: str
    """robosuite object model (``objects/<model>.xml``)."""
    x: float
    y: float


# Tall obstacles (cereal box, bottle) stand just beside the straight can-goal line, low ones
# (lemon, bread) on it: the straight line hits or grazes all four, the ideal path passes
# over the low ones and around the tall ones with the clearance margin.
DEFAULT_OBSTACLES = (
    ObstaclePlacement("lemon", -0.105, -0.075),
    ObstaclePlacement("cereal", -0.015, -0.030),
    ObstaclePlacement("bottle", -0.045, 0.055),
    ObstaclePlacement("bread", -0.120, 0.080),
)


@dataclass(frozen=True)
class SceneConfig:
    """Layout and control of the scene (world frame, metres; the table is centred at the origin)."""

    action: str = "position"
    """Arm controller: ``position`` (OSC_POSITION, gripper kept pointing down) or ``pose`` (OSC_POSE)."""
    control_freq: int = 20
    """Control steps per second (Hz)."""
    horizon: int = 1000
    """Control steps per episode."""
    can_xy: tuple[float, float] = (-0.10, -0.20)
    """Nominal start of the can (metres)."""
    can_jitter: float = 0.015
    """Seeded uniform offset of the can's start in x and y, in [-jitter, +jitter] (metres)."""
    goal_xy: tuple[float, float] = (-0.10, 0.22)
    """Centre of the goal disc (metres)."""
    goal_radius: float = 0.05
    """The can must rest with its centre within this horizontal distance of the goal (metres)."""
    obstacles: tuple[ObstaclePlacement, ...] = field(default=DEFAULT_OBSTACLES)
    impratio: float = 10.0
    """MuJoCo's ratio of frictional to normal constraint impedance. robosuite's 20 lets Jaco's
    fingers fling the held can away at the top of the lift in about 1 carry in 4 (the can
    leaves at 3 m/s); at 10 the scripted expert carried all 45 cans of a test to the goal."""


def controller_config(action: str) -> dict:
    """robosuite's BASIC composite controller for Jaco with the chosen arm part (OSC_POSITION or OSC_POSE)."""
    if action not in ACTION_MODES:
        raise ValueError(f"action must be one of {', '.join(ACTION_MODES)}, not {action!r}")
    suite = robosuite()
    config = suite.load_composite_controller_config(controller="BASIC", robot="Jaco")
    arm = config["body_parts"]["right"]
    if action == "position":
        # Same gains and limits as the pose controller, without the orientation part: the
        # controller then holds the initial orientation, gripper pointing down.
        for key in ("orientation_limits", "uncouple_pos_ori"):
            arm.pop(key, None)
        arm.update(type="OSC_POSITION", output_max=arm["output_max"][:3], output_min=arm["output_min"][:3])
    return config


def _task_class():
    """The robosuite environment class, built on first use so that importing this module stays cheap."""
    suite = robosuite()
    from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
    from robosuite.models.arenas import TableArena
    from robosuite.models.objects import CanObject, CylinderObject, MujocoXMLObject
    from robosuite.models.tasks import ManipulationTask
    from robosuite.utils.mjcf_utils import array_to_string, xml_path_completion

    class ClutteredPickPlace(suite.Lift):
        """Lift's table and arm with a can to carry past fixed obstacles to a goal disc."""

        def __init__(self, scene: SceneConfig, **kwargs):
            self.scene = scene
            self.can_start_xy = np.asarray(scene.can_xy, dtype=float)
            super().__init__(**kwargs)

        def _load_model(self):
            ManipulationEnv._load_model(self)
            robot = self.robots[0].robot_model
            robot.set_base_xpos(robot.base_xpos_offset["table"](self.table_full_size[0]))
            arena = TableArena(
                table_full_size=self.table_full_size, table_friction=self.table_friction, table_offset=self.table_offset
            )
            arena.set_origin([0, 0, 0])
            self.can = CanObject(name="can")
            self.obstacle_models = []
            for placement in self.scene.obstacles:
                obstacle = MujocoXMLObject(
                    xml_path_completion(f"objects/{placement.model}.xml"),
                    name=placement.model,
                    joints=None,
                    obj_type="all",
                    duplicate_collision_geoms=True,
                )
                z = TABLE_TOP - obstacle.bottom_offset[2]
                obstacle.get_obj().set("pos", array_to_string([placement.x, placement.y, z]))
                self.obstacle_models.append(obstacle)
            self.goal = CylinderObject(
                name="goal",
                size=[self.scene.goal_radius, 0.001],
                rgba=[0.55, 0.55, 0.55, 1.0],
                obj_type="visual",
                joints=None,
            )
            self.goal.get_obj().set("pos", array_to_string([*self.scene.goal_xy, TABLE_TOP + 0.001]))
            self.model = ManipulationTask(
                mujoco_arena=arena,
                mujoco_robots=[robot],
                mujoco_objects=[self.can, *self.obstacle_models, self.goal],
            )
            self.model.root.find("option").set("impratio", str(self.scene.impratio))

        def _setup_references(self):
            ManipulationEnv._setup_references(self)
            self.can_body_id = self.sim.model.body_name2id(self.can.root_body)
            self._stand_obstacles_on_table()

        def _stand_obstacles_on_table(self):
            # The models' bottom sites do not always match their meshes: move each fixed
            # obstacle so that its collision geometry touches the table top (idempotent).
            model = self.sim.model
            self.sim.forward()
            for obstacle in self.obstacle_models:
                lo, _ = geoms_bounds(self.sim, obstacle.contact_geoms)
                model.body_pos[model.body_name2id(obstacle.root_body)][2] += TABLE_TOP - lo[2]
            self.sim.forward()
            # where the can's body origin sits above its lowest collision point
            can_lo, _ = geoms_bounds(self.sim, self.can.contact_geoms)
            self.can_rest_height = float(self.sim.data.body_xpos[self.can_body_id][2] - can_lo[2])

        def _setup_observables(self):
            # Only the robot's own observables: the task's observation vector is built once
            # per control step by the gym environment rather than at every physics substep.
            return ManipulationEnv._setup_observables(self)

        def _reset_internal(self):
            ManipulationEnv._reset_internal(self)
            z = TABLE_TOP + self.can_rest_height
            pose = np.concatenate([self.can_start_xy, [z], [1.0, 0.0, 0.0, 0.0]])
            self.sim.data.set_joint_qpos(self.can.joints[0], pose)

        def reward(self, action=None):
            return 0.0  # rewards are computed by rlihf_cli.sim.rewards from the task state

        def _check_success(self):
            return False  # success is judged by the gym environment (rlihf_cli.sim.env)

    return ClutteredPickPlace


def make_task(scene: SceneConfig):
    """A headless robosuite instance of the scene (no cameras, no renderer, episode end left to gymnasium)."""
    return _task_class()(
        scene,
        robots="Jaco",
        controller_configs=controller_config(scene.action),
        initialization_noise=None,
        use_camera_obs=False,
        use_object_obs=False,
        has_renderer=False,
        has_offscreen_renderer=False,
        control_freq=scene.control_freq,
        horizon=scene.horizon,
        ignore_done=True,
        hard_reset=False,
    )


def geoms_bounds(sim, geom_names) -> tuple[np.ndarray, np.ndarray]:
    """World-frame axis-aligned bounds (lo, hi) of the named geoms in the current state."""
    model, data = sim.model, sim.data
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for name in geom_names:
        gid = model.geom_name2id(name)
        centre_local, half = model.geom_aabb[gid][:3], model.geom_aabb[gid][3:]
        rotation = data.geom_xmat[gid].reshape(3, 3)
        centre = data.geom_xpos[gid] + rotation @ centre_local
        extent = np.abs(rotation) @ half
        lo, hi = np.minimum(lo, centre - extent), np.maximum(hi, centre + extent)
    return lo, hi


def obstacle_boxes(task) -> list[Box]:
    """Bounding boxes of each fixed obstacle's collision geoms, read from the compiled model."""
    boxes = []
    for obstacle in task.obstacle_models:
        lo, hi = geoms_bounds(task.sim, obstacle.contact_geoms)
        boxes.append(Box(obstacle.name, tuple(lo.round(4)), tuple(hi.round(4))))
    return boxes
