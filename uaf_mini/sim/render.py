"""Fast headless rendering of the six dataset cameras.

MuJoCo's default offscreen settings (a 4096 shadow map and 4x multisampling)
cost about 50 ms per frame on a CPU renderer; with shadows and multisampling
off a 96x128 frame takes about 1.5 ms. The scene is built with those settings
(:func:`uaf_mini.sim.scene.build_spec`) and :class:`CameraRig` also switches
the shadow and reflection flags off.

Headless OpenGL is selected by ``MUJOCO_GL`` (``egl`` or ``osmesa``); it is set
to ``egl`` here unless the environment already chose a backend.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402


class CameraRig:
    """Renders named cameras of one model at one image size.

    Args:
        model: The compiled model.
        image_size: ``(height, width)``.

    Raises:
        ValueError: If the size is not positive or exceeds the model's
            offscreen buffer.
    """

    def __init__(self, model: mujoco.MjModel, image_size: tuple[int, int]):
        h, w = (int(v) for v in image_size)
        if h <= 0 or w <= 0:
            raise ValueError(f"image_size must be positive (height, width), got {image_size}")
        max_w, max_h = model.vis.global_.offwidth, model.vis.global_.offheight
        if w > max_w or h > max_h:
            raise ValueError(
                f"image_size {image_size} exceeds the offscreen buffer {max_h}x{max_w}; "
                "build the scene with a larger image_size"
            )
        self.model = model
        self.image_size = (h, w)
        self.renderer = mujoco.Renderer(model, h, w)
        flags = self.renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._cam_ids = {model.camera(i).name: i for i in range(model.ncam)}

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """Render one camera as a uint8 ``(H, W, 3)`` array."""
        if camera not in self._cam_ids:
            raise KeyError(f"unknown camera '{camera}'; the model has {sorted(self._cam_ids)}")
        self.renderer.update_scene(data, camera=self._cam_ids[camera])
        return self.renderer.render().copy()

    def close(self) -> None:
        """Free the OpenGL context."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


def mosaic(images: dict[str, np.ndarray], cols: int = 3) -> np.ndarray:
    """Tile images (same size) row-major into one array."""
    arrs = list(images.values())
    h, w, c = arrs[0].shape
    rows = (len(arrs) + cols - 1) // cols
    out = np.zeros((rows * h, cols * w, c), dtype=arrs[0].dtype)
    for k, a in enumerate(arrs):
        r, cc = divmod(k, cols)
        out[r * h : (r + 1) * h, cc * w : (cc + 1) * w] = a
    return out
