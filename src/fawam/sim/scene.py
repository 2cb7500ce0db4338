"""The MJCF a task's model is compiled from (fawam.sim.env): the task's scene and contact pairs,
the suite's robot, lights and the two fixed cameras (the wrist camera rides the robot); and the
spring mount suite v1 stands a task's object on (docs/suite_v1.md).

A spring mount sits inside one of the task's mocap bodies: on v0 it is nothing (the object's
geoms are the mocap body's, rigid, and the model is v0's, byte for byte), on v1 a
gravity-compensated body of the object's mass on a slide joint along the mocap body's z, its
stiffness drawn per episode (`mount_stiffness_n_per_m`, hidden) and its damping that of a rubber
mount.
"""

from __future__ import annotations

import mujoco
import numpy as np

from fawam.sim.robot import lookat_xyaxes
from fawam.suite import PHYSICS_HZ

# Pre-registered with their reasons in docs/suite_v1.md: a board on a light easel or a vase in a
# foam cradle, from softer than the wrist impedance (600 N/m) to five times stiffer, and a rubber
# mount's damping ratio.
MOUNT_STIFFNESS_N_PER_M = (300.0, 3000.0)
MOUNT_DAMPING_RATIO = 0.1


def model_xml(env, robot_xml: tuple[str, str, str]) -> str:
    """The whole model of `env` (a ContactTaskEnv) with the robot's (body, actuators, sensors)."""
    body, actuators, sensors = robot_xml
    c = env.scene_center
    front_pos = c + np.array([0.0, -0.75, 0.45])
    top_pos = c + np.array([0.0, -0.05, 0.85])
    H, W = env.config.image_height, env.config.image_width
    return f"""
<mujoco model="fawam_{env.task_name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{1.0 / PHYSICS_HZ:.10f}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality offsamples="0" numslices="12" numstacks="8" shadowsize="0"/>
    <global offwidth="{max(W, 256)}" offheight="{max(H, 192)}"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5"/>
  </visual>
  <worldbody>
    <light pos="{c[0]} {c[1] - 0.3} 1.5" dir="0 0.2 -1" castshadow="false" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" size="1 1 0.5" pos="0 0 -0.3" rgba="0.3 0.3 0.32 1" contype="0" conaffinity="0"/>
    <camera name="front" pos="{front_pos[0]:.4f} {front_pos[1]:.4f} {front_pos[2]:.4f}" xyaxes="{lookat_xyaxes(front_pos, c)}" fovy="50"/>
    <camera name="top" pos="{top_pos[0]:.4f} {top_pos[1]:.4f} {top_pos[2]:.4f}" xyaxes="{lookat_xyaxes(top_pos, c, up=(0, 1, 0))}" fovy="45"/>
{env.scene_xml()}
{body}
  </worldbody>
  <contact>
{env.contact_xml()}
  </contact>
  <actuator>
{actuators}
  </actuator>
  <sensor>
{sensors}
  </sensor>
</mujoco>"""


def mount_xml(body: str | None, mass_kg: float, closing: bool = False) -> str:
    """The opening (or, `closing`, the end) of the spring mount inside the mocap body `body`;
    nothing for None (v0, or a task without a mount)."""
    if body is None:
        return ""
    if closing:
        return "      </body>"
    m = mass_kg
    return (f'      <body name="{body}_on_mount" gravcomp="1">\n'
            f'        <joint name="{body}_mount" type="slide" axis="0 0 1"/>\n'
            f'        <inertial pos="0 0 0" mass="{m}" diaginertia="{m * 0.01} {m * 0.01} {m * 0.01}"/>')


class SpringMount:
    """The compiled mount of `body` (one `mount_xml` put in the model): set per episode, read per tick."""

    def __init__(self, model: mujoco.MjModel, body: str, mass_kg: float):
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{body}_mount")
        if joint < 0:
            raise ValueError(f"the model has no spring mount for {body!r}")
        self.model, self.mass_kg = model, mass_kg
        self.joint, self.qadr, self.dof = joint, model.jnt_qposadr[joint], model.jnt_dofadr[joint]

    def set_stiffness(self, k_n_per_m: float) -> None:
        self.model.jnt_stiffness[self.joint] = k_n_per_m
        self.model.dof_damping[self.dof] = 2.0 * MOUNT_DAMPING_RATIO * np.sqrt(k_n_per_m * self.mass_kg)

    def deflection_m(self, data: mujoco.MjData) -> float:
        """How far the mount has moved the body along the mocap body's z now."""
        return float(data.qpos[self.qadr])
