"""mjx_polyflap: the Katana/polyflap push scenario as one batched MuJoCo MJX simulation.

Scenario: ``docs/scenario.md`` (robot, polyflap, 18 start positions, push protocol, labels of
the seed paper). Public API (usage in the project README):

* configs: ``SceneConfig``, ``ActionConfig``, ``PushConfig``, ``LabelConfig``, ``EncodingConfig``,
  ``SimConfig``, ``ScenarioConfig``
* actions: ``Actions``, ``select_actions``
* simulation: ``simulate`` (native ``mujoco.rollout`` or MJX ``jit(vmap(scan))``; ``"auto"``
  picks by ``resolve_backend``), ``rollout`` (one MJX push), ``build_mjcf`` / ``build_model``
  (the scene), ``frames_per_speed`` (recorded steps per speed)
* data: ``Dataset``, ``load_dataset``, ``LABELS``, ``LABEL_NAMES``, ``OUTCOMES``, ``COLUMNS`` /
  ``COMPONENTS`` (array columns, "flap.roll" -> (array, column); "rel.*" in the polyflap's own
  frame), ``encode_inputs`` / ``decode_inputs`` (input symbols and their parts), ``SPEED_NAMES``,
  ``contact_rates`` (per start position)
* arm: ``solve_ik``, ``REACH_TOLERANCE``, ``IKConfig``; pictures: ``render_frame``, ``render_frames``,
  ``render_images``, ``render_pose``, ``render_animation``
"""

from mjx_polyflap._actions import Actions, push_lines, select_actions
from mjx_polyflap._config import (
    SPEED_NAMES,
    ActionConfig,
    EncodingConfig,
    LabelConfig,
    PushConfig,
    ScenarioConfig,
    SceneConfig,
    SimConfig,
)
from mjx_polyflap._dataset import COLUMNS, COMPONENTS, LABEL_NAMES, Dataset, load_dataset
from mjx_polyflap._labels import (
    LABELS,
    OUTCOMES,
    contact_rates,
    decode_inputs,
    encode_inputs,
    frames_per_speed,
    rpy_to_matrix,
    tilt_from_qpos,
)
from mjx_polyflap._rollout import rollout
from mjx_polyflap._scene import build_mjcf, build_model
from mjx_polyflap._simulate import resolve_backend, simulate

__all__ = [
    "COLUMNS",
    "COMPONENTS",
    "LABELS",
    "LABEL_NAMES",
    "OUTCOMES",
    "SPEED_NAMES",
    "ActionConfig",
    "Actions",
    "Dataset",
    "EncodingConfig",
    "LabelConfig",
    "PushConfig",
    "ScenarioConfig",
    "SceneConfig",
    "SimConfig",
    "build_mjcf",
    "build_model",
    "contact_rates",
    "decode_inputs",
    "encode_inputs",
    "frames_per_speed",
    "load_dataset",
    "push_lines",
    "resolve_backend",
    "rollout",
    "rpy_to_matrix",
    "select_actions",
    "simulate",
    "tilt_from_qpos",
]

# IK and rendering, re-exported lazily: importing the package (to simulate or load a dataset) does
# not pull in OpenGL or compile the IK solver.
_LAZY = {
    "solve_ik": "mjx_polyflap._ik",
    "REACH_TOLERANCE": "mjx_polyflap._ik",
    "IKConfig": "mjx_polyflap._ik",
    "render_frame": "mjx_polyflap._render",
    "render_frames": "mjx_polyflap._render",
    "render_images": "mjx_polyflap._render",
    "render_pose": "mjx_polyflap._render",
    "render_poses": "mjx_polyflap._render",
    "render_animation": "mjx_polyflap._render",
}
__all__ += sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mjx_polyflap' has no attribute {name!r}")
