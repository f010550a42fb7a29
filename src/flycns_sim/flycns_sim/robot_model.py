"""Build the MuJoCo model of Playground's feet-only Go1 on flat terrain from the `playground` wheel.

The wheel ships the XML but not the Menagerie meshes it references. The meshes are only
visual (the feet spheres are the sole colliding geoms), so removing them before compiling
leaves the dynamics unchanged and lets the model compile without Menagerie.
"""
from __future__ import annotations

import importlib.util
import pathlib

import mujoco
import numpy as np

from flycns_sim.config import Go1EnvConfig

SCENE_XML = "scene_mjx_feetonly_flat_terrain.xml"
_GO1_SUBDIR = ("_src", "locomotion", "go1", "xmls")

FEET = ("FR", "FL", "RR", "RL")  # site and geom names, in the actuator (limb) order
TORSO_BODY = "trunk"


def playground_xml_dir() -> pathlib.Path:
    """Folder of the Go1 XMLs inside the installed `playground` wheel, found without importing it.

    Importing mujoco_playground pulls in JAX and tries to clone Menagerie, so only the
    package's location is looked up.
    """
    spec = importlib.util.find_spec("mujoco_playground")
    roots = list(spec.submodule_search_locations or []) if spec is not None else []
    for root in roots:
        folder = pathlib.Path(root).joinpath(*_GO1_SUBDIR)
        if (folder / SCENE_XML).is_file():
            return folder
    raise FileNotFoundError(
        "The Go1 model files of MuJoCo Playground were not found. Install them with "
        "`pip install --no-deps playground==0.2.0` (the XMLs are read from the wheel; "
        "JAX is not needed)."
    )


def _add_world_feet_sensors(spec: mujoco.MjSpec) -> None:
    # World-frame foot positions (for clearance) and actuator forces land in sensordata,
    # so one copy per environment gathers everything the observation and reward need.
    for foot in FEET:
        spec.add_sensor(
            name=f"{foot}_world_pos",
            type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            objname=foot,
        )
    for actuator in spec.actuators:
        spec.add_sensor(
            name=f"{actuator.name}_force",
            type=mujoco.mjtSensor.mjSENS_ACTUATORFRC,
            objtype=mujoco.mjtObj.mjOBJ_ACTUATOR,
            objname=actuator.name,
        )


def build_model(config: Go1EnvConfig) -> mujoco.MjModel:
    """Compile the Go1 scene with the task's timestep and PD gains (as Playground's Go1Env does)."""
    spec = mujoco.MjSpec.from_file(str(playground_xml_dir() / SCENE_XML))
    for geom in [g for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH]:
        spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    _add_world_feet_sensors(spec)
    model = spec.compile()

    model.opt.timestep = config.sim_dt
    model.opt.ccd_iterations = config.ccd_iterations
    if config.solver_iterations is not None:
        model.opt.iterations = config.solver_iterations
    if config.solver_ls_iterations is not None:
        model.opt.ls_iterations = config.solver_ls_iterations
    model.dof_damping[6:] = config.Kd
    model.actuator_gainprm[:, 0] = config.Kp
    model.actuator_biasprm[:, 1] = -config.Kp
    return model


class SensorLayout:
    """Slices of sensordata for each named sensor the environment reads."""

    def __init__(self, model: mujoco.MjModel):
        self.nsensordata = model.nsensordata
        self._model = model

    def slice(self, name: str) -> slice:
        sensor = self._model.sensor(name)
        start = int(self._model.sensor_adr[sensor.id])
        return slice(start, start + int(self._model.sensor_dim[sensor.id]))

    def indices(self, names: list[str]) -> np.ndarray:
        return np.concatenate([np.arange(self.slice(n).start, self.slice(n).stop) for n in names])
