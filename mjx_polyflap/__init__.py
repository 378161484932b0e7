"""mjx_polyflap: the Katana/polyflap push scenario as one batched MuJoCo MJX simulation.

Scenario: ``shared/docs/scenario.md`` (robot, polyflap, 18 start positions, push protocol, labels of
the seed paper). Public API (see the contract in the project README):

* configs: ``SceneConfig``, ``ActionConfig``, ``PushConfig``, ``LabelConfig``, ``EncodingConfig``,
  ``SimConfig``, ``Config``
* actions: ``Actions``, ``select_actions``
* simulation: ``simulate`` (MJX ``jit(vmap(scan))`` or native ``mujoco.rollout``), ``rollout``
  (one MJX push), ``build_mjcf`` / ``build_model`` (the scene)
* data: ``Dataset``, ``load_dataset``, ``LABELS``, ``OUTCOMES``, ``encode_inputs``
* arm (ARM helper): ``solve_ik``, ``REACH_TOLERANCE``, ``render_frame``, ``render_animation``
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

# ARM helper's IK and rendering; re-exported lazily so this package imports (and simulates) while
# those modules are still being written, and so importing it does not pull in OpenGL.
_LAZY = {
    "solve_ik": "mjx_polyflap._ik",
    "REACH_TOLERANCE": "mjx_polyflap._ik",
    "IKConfig": "mjx_polyflap._ik",
    "render_frame": "mjx_polyflap._render",
    "render_animation": "mjx_polyflap._render",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mjx_polyflap' has no attribute {name!r}")
