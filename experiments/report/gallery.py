"""The state gallery: the polyflap and finger rendered at each state's mean pose.

A state's pose is the mean of the recorded poses of the frames quantized into it, the finger
and the arm's joints likewise (``states.py``), so a state whose frames lean over is drawn
leaning over; each thumbnail is captioned with the frames' mean tilt θ. Rendered offscreen
(MuJoCo, ``MUJOCO_GL=egl``) through ``mjx_polyflap._render.render_poses``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

import mjx_polyflap as mp
from experiments import _io
from experiments.config import ExperimentConfig
from experiments.report.figures import Figure, pyplot, save_figure
from experiments.report.states import StateInfo

__all__ = ["THUMB_SIZE", "gallery_camera", "render_gallery", "thumb_caption"]

THUMB_SIZE = (240, 180)  # px (width, height) of one state's thumbnail
_COLS = 4


def gallery_camera(infos: Sequence[StateInfo], yaw_deg: float) -> dict:
    """A free camera looking along the polyflap's fold line (the scene's yaw), aimed at the
    drawn states' mean polyflap position: the L profile, so tilt shows as it is (the view
    across the fold hides it; from the other end the arm stands in front)."""
    pts = np.asarray([i.pose[:3] for i in infos], np.float64).reshape(-1, 3)
    c = pts.mean(axis=0) if len(pts) else np.array([0.2, 0.2, 0.0])
    return {
        "lookat": (float(c[0]), float(c[1]), 0.05),  # m: mid-height of the 0.1 m flap
        "distance": 0.4,  # m: the polyflap, the finger and a fallen flap fit in the frame
        "azimuth": float(yaw_deg),
        "elevation": -15.0,
    }


def thumb_caption(info: StateInfo) -> str:
    """The line under a state's thumbnail: its frames' mean tilt θ, time of visit and count."""
    return (
        f"mean θ {info.mean_tilt_rad:+z.2f} rad, t ≈ {info.mean_time_s:.1f} s, {info.frames} frames"
    )


def render_gallery(
    config: ExperimentConfig,
    infos: Sequence[StateInfo],
    states: Sequence[int],
    directory: Path,
    path: Path,
    *,
    n_states: int,
    dpi: int,
) -> tuple[Figure, dict[int, str]]:
    """One thumbnail per state of ``states`` (most visited first) as ``directory/q<k>.png``, and
    the grid of them with each state's description as ``path``.

    Returns (the grid's Figure, {state: thumbnail file relative to the run directory}).
    """
    chosen = [infos[q] for q in states]
    w, h = THUMB_SIZE
    images = mp.render_poses(
        config.sim_config(),
        [(np.asarray(i.pose), np.asarray(i.joints), np.asarray(i.finger)) for i in chosen],
        width=w,
        height=h,
        camera=gallery_camera(chosen, config.scene.yaw_deg),
    )
    directory.mkdir(parents=True, exist_ok=True)
    thumbs = {}
    for info, img in zip(chosen, images, strict=True):
        f = directory / f"q{info.q}.png"
        _io.write_with(f, lambda p, img=img: Image.fromarray(img).save(p, format="PNG"))
        thumbs[info.q] = f"{directory.name}/{f.name}"
    plt = pyplot()
    rows = max(math.ceil(len(chosen) / _COLS), 1)
    fig, axes = plt.subplots(rows, _COLS, figsize=(2.6 * _COLS, 2.35 * rows + 0.5), dpi=dpi)
    for k, ax in enumerate(np.asarray(axes).reshape(-1)):
        ax.set_xticks([])
        ax.set_yticks([])
        if k >= len(chosen):
            ax.axis("off")
            continue
        info = chosen[k]
        ax.imshow(images[k])
        ax.set_title(f"q{info.q}: {info.description} → {info.leads_to}", fontsize=8)
        ax.set_xlabel(thumb_caption(info), fontsize=6.5)
    left_out = n_states - len(chosen)
    fig.suptitle(
        f"the {len(chosen)} most visited of {n_states} states, each at the mean pose of its frames"
        + (f" ({left_out} left out)" if left_out else ""),
        fontsize=9,
    )
    fig.tight_layout()
    record = save_figure(fig, path)
    plt.close(fig)
    return record, thumbs
