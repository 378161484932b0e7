"""The Neuronics Katana 6M180 arm: MJCF body tree and pure-JAX forward kinematics.

The seed paper's robot is a Katana 6M180 that pushes the polyflap with a ball
finger. MuJoCo Menagerie has no Katana, so the model is written here from the
public ROS URDF (``katana_description/urdf/katana_300_6m180.urdf.xacro`` of
``katana_driver``; see ``docs/scenario.md``, "Arm"):

* J1 ``katana_motor1_pan_joint``: base yaw about +z, at height ``BASE_HEIGHT``
  above the arm base (the origin).
* J2, J3, J4 (``..._lift_joint``): three parallel pitch joints. At q = 0 every
  link points along the arm's +x (horizontal, forward). Positive J2 and J3
  lift the arm (MuJoCo axis -y in the link frame, URDF frame rpy = (pi/2, 0,
  0)); the URDF flips J4's frame (rpy = (pi, 0, 0)), so positive J4 turns the
  last link *down* (axis +y here). Link lengths ``LINK_LENGTHS``.
* J5 ``katana_motor5_wrist_roll_joint``: roll about the last link's axis at
  the flange (URDF axis -x of link 4).
* The finger: a ``FINGER_LENGTH`` rod on the flange, along the roll axis,
  ending in a ball of radius ``FINGER_RADIUS`` (the ball centre is the point
  the IK places). "Finger pointing straight down" therefore means the last
  link is vertical, absolute pitch J2 + J3 - J4 = -pi/2; the wrist roll then
  only spins the ball, so the IK fixes it at 0.

With these conventions the URDF's joint limits (radians, ``JOINT_LIMITS``)
mean what they mean on the robot. Every geom is a visual capsule/sphere
(``contype=0 conaffinity=0``); the physics model pushes with a separate ball
(a dynamic ball held to a mocap target on the push line, docs/scenario.md "Driving the
finger"), so the arm's links never take part in the contact dynamics; only its base is a
collider (``SceneConfig.arm_base``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "BASE_HEIGHT",
    "BODY_NAMES",
    "FINGER_BODY",
    "FINGER_LENGTH",
    "FINGER_RADIUS",
    "JOINT_LIMITS",
    "JOINT_NAMES",
    "LINK_LENGTHS",
    "LINK_MASSES",
    "N_JOINTS",
    "arm_qpos_adr",
    "arm_xml",
    "finger_axis",
    "finger_position",
]

BASE_HEIGHT = 0.2015  # m, arm base (origin) to the J1/J2 axes
LINK_LENGTHS = (0.190, 0.139, 0.1523)  # m, J2->J3, J3->J4, J4->flange
FINGER_LENGTH = 0.135  # m, flange -> ball centre, along the roll axis
FINGER_RADIUS = 0.015  # m, the ball
# kg: pan link, lift links 2..4, wrist-roll link (URDF inertials, 3 decimals)
LINK_MASSES = (0.748, 0.802, 0.792, 0.691, 0.256)

JOINT_NAMES = (
    "katana_motor1_pan_joint",
    "katana_motor2_lift_joint",
    "katana_motor3_lift_joint",
    "katana_motor4_lift_joint",
    "katana_motor5_wrist_roll_joint",
)
N_JOINTS = len(JOINT_NAMES)
# rad, [5, 2] (lower, upper) per joint J1..J5, from the URDF (KNI encoder limits)
JOINT_LIMITS = np.array(
    [
        [-3.025528, 2.891097],
        [-0.135228, 2.168572],
        [-2.221804, 2.054223],
        [-2.033309, 1.876133],
        [-2.993240, 2.870985],
    ],
    dtype=np.float64,
)
JOINT_LIMITS.setflags(write=False)

BODY_NAMES = (
    "katana_base",
    "katana_pan_link",
    "katana_lift2_link",
    "katana_lift3_link",
    "katana_lift4_link",
    "katana_wrist_link",
    "katana_finger_ball",
)
FINGER_BODY = BODY_NAMES[-1]  # body whose origin is the ball centre

# Visual geom defaults: never collide, grey links, orange ball.
_VIS = 'contype="0" conaffinity="0" group="1"'
_GREY = 'rgba="0.62 0.64 0.68 1"'
_DARK = 'rgba="0.25 0.26 0.30 1"'
_BALL = 'rgba="0.95 0.45 0.10 1"'


def _f(x: float) -> str:
    return repr(float(x))


def _range(i: int) -> str:
    lo, hi = JOINT_LIMITS[i]
    return f"{_f(lo)} {_f(hi)}"


def arm_xml(*, finger_collides: bool = False) -> str:
    """MJCF ``<body>`` tree of the Katana 6M180 with its ball finger.

    Insert the returned text into a ``<worldbody>``; the arm base sits at the
    origin of the enclosing frame. Joint ``range`` values are in radians, so
    the enclosing model must declare ``<compiler angle="radian"/>`` (MuJoCo's
    default is degrees, which would make every limit 57x too wide);
    ``arm_qpos_adr`` checks a compiled model's ranges against ``JOINT_LIMITS``.

    Args:
      finger_collides: if True the finger ball gets ``contype=conaffinity=1``
        (a physics model driven through the arm's joints); the default keeps
        every arm geom visual, as the render model needs (the physics model
        pushes with its own mocap ball).

    Returns:
      MJCF text: one ``<body name="katana_base">`` element.
    """
    l2, l3, l4 = LINK_LENGTHS
    m1, m2, m3, m4, m5 = LINK_MASSES
    ball_contact = 'contype="1" conaffinity="1"' if finger_collides else _VIS
    j = JOINT_NAMES
    # Inertials: URDF masses; centres of mass along the links and diagonal
    # inertias rounded from the URDF tensors (the arm is kinematic here, so
    # only plausibility matters).
    return f"""
<body name="{BODY_NAMES[0]}" pos="0 0 0">
  <geom name="katana_base_plate" type="capsule" fromto="0 0 0.01 0 0 0.06" size="0.07" {_VIS} {_DARK}/>
  <geom name="katana_base_column" type="capsule" fromto="0 0 0.06 0 0 {_f(BASE_HEIGHT - 0.05)}" size="0.045" {_VIS} {_GREY}/>
  <body name="{BODY_NAMES[1]}" pos="0 0 {_f(BASE_HEIGHT)}">
    <joint name="{j[0]}" type="hinge" axis="0 0 1" limited="true" range="{_range(0)}"/>
    <inertial pos="0 0 -0.017" mass="{_f(m1)}" diaginertia="0.00174 0.00135 0.00100"/>
    <geom name="katana_shoulder" type="capsule" fromto="0 0.045 0 0 -0.045 0" size="0.04" {_VIS} {_DARK}/>
    <body name="{BODY_NAMES[2]}" pos="0 0 0">
      <joint name="{j[1]}" type="hinge" axis="0 -1 0" limited="true" range="{_range(1)}"/>
      <inertial pos="0.0924 0 0" mass="{_f(m2)}" diaginertia="0.00048 0.00431 0.00463"/>
      <geom name="katana_link2" type="capsule" fromto="0 0 0 {_f(l2)} 0 0" size="0.03" {_VIS} {_GREY}/>
      <body name="{BODY_NAMES[3]}" pos="{_f(l2)} 0 0">
        <joint name="{j[2]}" type="hinge" axis="0 -1 0" limited="true" range="{_range(2)}"/>
        <inertial pos="0.058 0 0" mass="{_f(m3)}" diaginertia="0.00116 0.00231 0.00313"/>
        <geom name="katana_elbow" type="capsule" fromto="0 0.035 0 0 -0.035 0" size="0.032" {_VIS} {_DARK}/>
        <geom name="katana_link3" type="capsule" fromto="0 0 0 {_f(l3)} 0 0" size="0.026" {_VIS} {_GREY}/>
        <body name="{BODY_NAMES[4]}" pos="{_f(l3)} 0 0">
          <joint name="{j[3]}" type="hinge" axis="0 1 0" limited="true" range="{_range(3)}"/>
          <inertial pos="0.0504 0 0" mass="{_f(m4)}" diaginertia="0.00077 0.00150 0.00189"/>
          <geom name="katana_wrist" type="capsule" fromto="0 0.03 0 0 -0.03 0" size="0.027" {_VIS} {_DARK}/>
          <geom name="katana_link4" type="capsule" fromto="0 0 0 {_f(l4 - 0.02)} 0 0" size="0.022" {_VIS} {_GREY}/>
          <body name="{BODY_NAMES[5]}" pos="{_f(l4)} 0 0">
            <joint name="{j[4]}" type="hinge" axis="-1 0 0" limited="true" range="{_range(4)}"/>
            <inertial pos="0.003 0 0" mass="{_f(m5)}" diaginertia="0.00013 0.00012 0.00009"/>
            <geom name="katana_flange" type="capsule" fromto="-0.02 0 0 0.005 0 0" size="0.024" {_VIS} {_DARK}/>
            <geom name="katana_finger_rod" type="capsule" fromto="0 0 0 {_f(FINGER_LENGTH - FINGER_RADIUS)} 0 0" size="0.005" {_VIS} {_GREY}/>
            <body name="{BODY_NAMES[6]}" pos="{_f(FINGER_LENGTH)} 0 0">
              <geom name="katana_finger_ball_geom" type="sphere" size="{_f(FINGER_RADIUS)}" {ball_contact} {_BALL} mass="0.01"/>
              <site name="katana_finger_tip" size="0.004"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </body>
</body>
"""


def arm_qpos_adr(model) -> np.ndarray:
    """qpos addresses of J1..J5 in a compiled ``mujoco.MjModel`` holding ``arm_xml()``.

    Raises ValueError if a joint is missing or its range differs from
    ``JOINT_LIMITS`` (e.g. the model was compiled with ``angle="degree"``).

    Returns:
      int array [5].
    """
    import mujoco  # local: keep this module importable without touching MuJoCo

    adr = []
    for i, name in enumerate(JOINT_NAMES):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:
            raise ValueError(f"model has no joint {name!r}: insert arm_xml() into its worldbody")
        if not np.allclose(model.jnt_range[jid], JOINT_LIMITS[i], atol=1e-6):
            raise ValueError(
                f"joint {name!r} range {model.jnt_range[jid].tolist()} != JOINT_LIMITS[{i}] "
                f'{JOINT_LIMITS[i].tolist()} rad: compile with <compiler angle="radian"/>'
            )
        adr.append(int(model.jnt_qposadr[jid]))
    return np.asarray(adr, dtype=np.int64)


def _absolute_pitches(q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Link pitch above the horizontal of links 2, 3 and 4 (+finger), rad."""
    a1 = q[1]
    a2 = a1 + q[2]
    a3 = a2 - q[3]  # J4's axis is flipped (URDF rpy = (pi, 0, 0))
    return a1, a2, a3


def finger_position(q: jax.Array) -> jax.Array:
    """Ball-centre position of the finger for ONE joint configuration.

    Closed-form forward kinematics of the chain in ``arm_xml`` (base yaw, three
    parallel pitch joints, wrist roll on the finger axis, which therefore does
    not move the ball): with absolute link pitches a1 = q2, a2 = q2 + q3,
    a3 = a2 - q4 and reach r = l2 cos a1 + l3 cos a2 + (l4 + f) cos a3,
    p = (r cos q1, r sin q1, h + l2 sin a1 + l3 sin a2 + (l4 + f) sin a3).

    Args:
      q: joint angles J1..J5, rad, shape [5].

    Returns:
      ball centre in the arm-base frame, m, shape [3] (dtype of ``q``).
    """
    l2, l3, l4 = LINK_LENGTHS
    a1, a2, a3 = _absolute_pitches(q)
    lf = l4 + FINGER_LENGTH
    r = l2 * jnp.cos(a1) + l3 * jnp.cos(a2) + lf * jnp.cos(a3)
    z = BASE_HEIGHT + l2 * jnp.sin(a1) + l3 * jnp.sin(a2) + lf * jnp.sin(a3)
    return jnp.stack([r * jnp.cos(q[0]), r * jnp.sin(q[0]), z])


def finger_axis(q: jax.Array) -> jax.Array:
    """Unit vector from the flange to the ball for ONE configuration, shape [3].

    (0, 0, -1) is "finger pointing straight down"; ``q``: [5] rad.
    """
    _, _, a3 = _absolute_pitches(q)
    c = jnp.cos(a3)
    return jnp.stack([c * jnp.cos(q[0]), c * jnp.sin(q[0]), jnp.sin(a3)])
