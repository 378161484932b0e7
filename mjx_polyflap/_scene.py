"""The push scene as MJCF built from code: table plane, L-shaped polyflap, dynamic ball finger,
and the Katana's base as a static collider.

Body frame of ``"polyflap"`` (a free body with two box geoms): origin at the centre of the fold
line at table height, x along the fold line, the lying flap extending along -y, the standing flap
rising from the fold at ``fold_angle_deg`` from the lying flap (90° = vertical; larger angles lean
it away from the lying flap, towards +y). The body is placed at ``SceneConfig.position`` and
rotated by ``yaw_deg`` about the vertical.

The finger ``"finger"`` is a DYNAMIC ball of ``finger_radius`` / ``finger_mass`` on three world
slide joints (x, y, z; its qpos is the ball centre in world coordinates), held on the commanded
push line by a ``connect`` equality (time constant ``finger_timeconst``) to the mocap body
``"finger_target"``, which follows the exact line. Contacts therefore see the ball's real
velocity: a mocap ball has zero ``cvel`` while it moves, so contact damping saw a still finger
and it dug 1.5-2.5 mm into the 2 mm flap (scenario.md, "Driving the finger"). The soft weld's
steady lag for a constant force F is about (1-d)/d * F/m * timeconst^2 (d ~ 0.95 the impedance),
micrometres here; measured tracking error and penetration are in ``tests/mjx_polyflap/test_sim_physics.py``.
The ball collides only with the polyflap (not with the table; its line stays >= 5 mm above it).

The robot: the simulation has no arm links; the arm's base (plate + column, the capsule the
render model draws as ``katana_base_plate``; radius 0.07 m up to z = 0.13 m covers the 0.045 m
column wherever the 0.1 m polyflap can reach) is a static collider of the polyflap when
``SceneConfig.arm_base`` (default), so a polyflap slid towards the robot stops at its base
instead of entering it. The rest of the Katana is visual only (passed as ``arm_xml`` for
rendering).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from mjx_polyflap._config import SceneConfig

POLYFLAP_BODY = "polyflap"
FINGER_BODY = "finger"
TARGET_BODY = "finger_target"
FINGER_JOINTS = ("finger_x", "finger_y", "finger_z")
BASE_GEOM = "arm_base"
# The Katana base plate capsule (``_katana.arm_xml``'s ``katana_base_plate``): axis z 0.01..0.06 m.
BASE_FROM_TO = (0.0, 0.0, 0.01, 0.0, 0.0, 0.06)
BASE_RADIUS = 0.07  # m
N_QPOS = 10  # polyflap free joint (7) + ball slides (3)
N_QVEL = 9  # polyflap free joint (6) + ball slides (3)
TABLE_GEOM = "table"
FLAP_GEOMS = ("lying_flap", "standing_flap")
FINGER_GEOM = "finger_ball"


def rot_x(beta: float) -> np.ndarray:
    c, s = math.cos(beta), math.sin(beta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def flap_geometry(scene: SceneConfig) -> dict[str, np.ndarray]:
    """Box centres/half-sizes/rotation of the two flaps in the polyflap body frame.

    The standing flap is the unrotated box (thin along y, extending along +z) rotated about x by
    ``beta = 90° - fold``, so its direction from the fold is ``(0, -cos(fold), sin(fold))``. Each
    box is lifted so that its lowest corner touches z = 0 (the table).
    """
    s, t = scene.flap_size, scene.flap_thickness
    fold = math.radians(scene.fold_angle_deg)
    beta = math.pi / 2 - fold
    lying_c = np.array([0.0, -s / 2, t / 2])
    lying_h = np.array([s / 2, s / 2, t / 2])
    direction = np.array([0.0, -math.cos(fold), math.sin(fold)])
    stand_c = direction * s / 2
    stand_h = np.array([s / 2, t / 2, s / 2])
    rot = rot_x(beta)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    # Each box is lifted so that its own lowest corner touches z = 0: the lying flap lies flat on
    # the table and the standing flap's bottom edge just touches it (the boxes overlap slightly at
    # the fold for fold != 90°, harmless inside one body). Lifting both by the common minimum
    # instead would leave the lying flap hovering and rocking down at start.
    stand_c = stand_c + np.array([0.0, 0.0, -(stand_c + (corners * stand_h) @ rot.T)[:, 2].min()])
    lying_c = lying_c + np.array([0.0, 0.0, -(lying_c + corners * lying_h)[:, 2].min()])
    return {
        "lying_pos": lying_c,
        "lying_half": lying_h,
        "stand_pos": stand_c,
        "stand_half": stand_h,
        "stand_beta": np.array(beta),
        "direction": direction,
    }


def _v(x) -> str:
    return " ".join(f"{float(v):.10g}" for v in np.atleast_1d(x))


def build_mjcf(scene: SceneConfig, *, arm_xml: str = "") -> str:
    """MJCF text of the push scene (see module docstring). ``arm_xml`` goes verbatim into
    ``<worldbody>`` (the visual arm; it must not collide)."""
    g = flap_geometry(scene)
    f = scene.friction
    half_mass = scene.mass / 2
    yaw = math.radians(scene.yaw_deg)
    px, py, pz = scene.position
    # contype 0 / conaffinity 1: collides with the polyflap (contype 1) only, not the ball.
    base = (
        f'    <geom name="{BASE_GEOM}" type="capsule" fromto="{_v(BASE_FROM_TO)}" '
        f'size="{BASE_RADIUS:.10g}" contype="0" conaffinity="1" rgba="0.25 0.26 0.3 0.35"/>\n'
        if scene.arm_base
        else ""
    )
    return f"""<mujoco model="polyflap_push">
  <compiler angle="radian"/>
  <option timestep="{scene.timestep:.10g}" iterations="{scene.solver_iterations}"
          ls_iterations="{scene.ls_iterations}" gravity="0 0 -9.81"/>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <default><geom solref="{scene.contact_timeconst:.10g} 1"/></default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.8" rgb2="0.7 0.7 0.68"
             width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="8 8" reflectance="0.05"/>
  </asset>
  <worldbody>
    <light name="key" pos="0.3 -0.4 1.2" dir="-0.1 0.3 -1" diffuse="0.8 0.8 0.8"/>
    <light name="fill" pos="-0.5 0.5 1.0" dir="0.5 -0.3 -1" diffuse="0.3 0.3 0.3"/>
    <camera name="overview" pos="0.75 -0.45 0.55" xyaxes="0.6 0.8 0 -0.35 0.26 0.9"/>
    <geom name="{TABLE_GEOM}" type="plane" size="1 1 0.01" material="table"
          friction="{f:.10g} 0.005 0.0001" contype="1" conaffinity="1"/>
    <body name="{POLYFLAP_BODY}" pos="{px:.10g} {py:.10g} {pz:.10g}" euler="0 0 {yaw:.10g}">
      <freejoint name="{POLYFLAP_BODY}"/>
      <geom name="{FLAP_GEOMS[0]}" type="box" pos="{_v(g["lying_pos"])}" size="{_v(g["lying_half"])}"
            mass="{half_mass:.10g}" friction="{f:.10g} 0.005 0.0001" contype="1" conaffinity="3"
            rgba="0.85 0.35 0.2 1"/>
      <geom name="{FLAP_GEOMS[1]}" type="box" pos="{_v(g["stand_pos"])}" size="{_v(g["stand_half"])}"
            euler="{float(g["stand_beta"]):.10g} 0 0" mass="{half_mass:.10g}"
            friction="{f:.10g} 0.005 0.0001" contype="1" conaffinity="3" rgba="0.9 0.55 0.2 1"/>
    </body>
    <body name="{TARGET_BODY}" mocap="true" pos="0 0 0"/>
    <body name="{FINGER_BODY}" pos="0 0 0">
      <joint name="{FINGER_JOINTS[0]}" type="slide" axis="1 0 0"/>
      <joint name="{FINGER_JOINTS[1]}" type="slide" axis="0 1 0"/>
      <joint name="{FINGER_JOINTS[2]}" type="slide" axis="0 0 1"/>
      <geom name="{FINGER_GEOM}" type="sphere" size="{scene.finger_radius:.10g}"
            mass="{scene.finger_mass:.10g}" friction="{f:.10g} 0.005 0.0001" contype="2"
            conaffinity="0" rgba="0.2 0.3 0.8 1"/>
    </body>
{base}{arm_xml}
  </worldbody>
  <equality>
    <connect name="finger_weld" body1="{FINGER_BODY}" body2="{TARGET_BODY}" anchor="0 0 0"
             solref="{scene.finger_timeconst:.10g} 1"/>
  </equality>
</mujoco>
"""


def build_model(scene: SceneConfig, *, arm_xml: str = "") -> mujoco.MjModel:
    """Compiled ``MjModel`` of :func:`build_mjcf` (the simulation model when ``arm_xml=""``)."""
    return mujoco.MjModel.from_xml_string(build_mjcf(scene, arm_xml=arm_xml))
