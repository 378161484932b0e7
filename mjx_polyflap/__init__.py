"""mjx_polyflap: the Katana/polyflap push scenario as one batched MuJoCo MJX simulation.

Scenario: ``shared/docs/scenario.md`` (robot, polyflap, 18 start positions, push protocol, labels of
the seed paper). Public API (usage in the project README):

* configs: ``SceneConfig``, ``ActionConfig``, ``PushConfig``, ``LabelConfig``, ``EncodingConfig``,
  ``SimConfig``, ``Config``
* actions: ``Actions``, ``select_actions``
* simulation: ``simulate`` (MJX ``jit(vmap(scan))`` or native ``mujoco.rollout``), ``rollout``
  (one MJX push), ``build_mjcf`` / ``build_model`` (the scene)
* data: ``Dataset``, ``load_dataset``, ``LABELS``, ``OUTCOMES``, ``encode_inputs``
* arm: ``solve_ik``, ``REACH_TOLERANCE``, ``IKConfig``; pictures: ``render_frame``, ``render_frames``,
  ``render_images``, ``render_pose``, ``render_animation``
"""

from mjx_polyflap._actions import Actions, push_lines, select_actions
from mjx_polyflap._config import (
    ActionConfig,
    Config,
    EncodingConfig,
    LabelConfig,
    PushConfig,
    SceneConfig,
    SimConfig,
)
from mjx_polyflap._dataset import Dataset, load_dataset
from mjx_polyflap._records import LABELS, OUTCOMES, encode_inputs, tilt_from_qpos
from mjx_polyflap._rollout import rollout
from mjx_polyflap._scene import build_mjcf, build_model
from mjx_polyflap._simulate import simulate

__all__ = [
    "LABELS",
    "OUTCOMES",
    "ActionConfig",
    "Actions",
    "Config",
    "Dataset",
    "EncodingConfig",
    "LabelConfig",
    "PushConfig",
    "SceneConfig",
    "SimConfig",
    "build_mjcf",
    "build_model",
    "encode_inputs",
    "load_dataset",
    "push_lines",
    "rollout",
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
    "render_animation": "mjx_polyflap._render",
}
__all__ += sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mjx_polyflap' has no attribute {name!r}")
