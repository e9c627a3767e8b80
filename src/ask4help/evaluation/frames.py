"""What a person sees of an episode: the egocentric view and the top-down map of a task env.

Tasks whose env has ``render_egocentric()`` / ``render_topdown()`` (ObjectNav: through
``env.unwrapped``) show both; a task without them shows ``render()`` (``rgb_array``) as its only
view where it has one, and otherwise a blank grey tile: the page and the replays still work, they
just have nothing to draw. The expert's steps are framed in red, the agent's in grey.
"""

from __future__ import annotations

import base64
import io

import numpy as np

RED = (220, 20, 20)
GREY = (200, 200, 200)
BLANK = np.full((64, 64, 3), 128, dtype=np.uint8)


def _rgb(image) -> np.ndarray | None:
    if image is None:
        return None
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] < 3 or a.size == 0:
        return None
    return np.ascontiguousarray(a[..., :3].astype(np.uint8))


def views(env, tile_size: int | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """``(egocentric, top-down map or None)`` RGB images of ``env``'s current state."""
    task_env = getattr(env, "unwrapped", env)
    ego_fn = getattr(task_env, "render_egocentric", None)
    map_fn = getattr(task_env, "render_topdown", None)
    if callable(ego_fn) and callable(map_fn):
        return _rgb(ego_fn(tile_size)) if tile_size else _rgb(ego_fn()), \
            _rgb(map_fn(tile_size)) if tile_size else _rgb(map_fn())
    try:
        image = _rgb(env.render())
    except Exception:  # noqa: BLE001 - a task env without rgb_array rendering: nothing to draw
        image = None
    return (image if image is not None else BLANK), None


def _framed(image: np.ndarray, colour, width: int) -> np.ndarray:
    h, w, _ = image.shape
    out = np.empty((h + 2 * width, w + 2 * width, 3), dtype=np.uint8)
    out[:] = colour
    out[width:width + h, width:width + w] = image
    return out


def composed(ego: np.ndarray, topdown: np.ndarray | None, expert: bool, width: int = 6) -> np.ndarray:
    """Both views side by side (bottoms padded white to the same height), framed red where the
    expert takes the step."""
    parts = [ego] if topdown is None else [ego, topdown]
    height = max(p.shape[0] for p in parts)
    padded = []
    for p in parts:
        pad = np.full((height, p.shape[1], 3), 255, dtype=np.uint8)
        pad[: p.shape[0]] = p
        padded.append(pad)
        padded.append(np.full((height, 8, 3), 255, dtype=np.uint8))
    body = np.concatenate(padded[:-1], axis=1)
    return _framed(body, RED if expert else GREY, width)


def png_bytes(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def png_data_url(image: np.ndarray | None) -> str | None:
    if image is None:
        return None
    return "data:image/png;base64," + base64.b64encode(png_bytes(image)).decode("ascii")


__all__ = ["BLANK", "composed", "png_bytes", "png_data_url", "views"]
