"""What a person sees of an episode: the views of a task env's current state.

A :class:`FrameSource` says where the frames come from, tried in this order:

1. ``render_egocentric()`` and ``render_topdown()`` (ObjectNav): the egocentric view and the map;
2. ``render()``, where it gives an RGB array (an env made with ``render_mode="rgb_array"``);
3. a MiniGrid-style ``get_frame()`` (what MiniGrid's ``render()`` draws in ``rgb_array`` mode);
4. the observation, where it is an image (an H x W x 3 uint8 array, or a dict with one as ``image``).

Hooks (``render_egocentric``, ``render_topdown``, ``get_frame``) are found through wrappers: ``env``,
``env.env``, ... then ``env.unwrapped``, the first that has the hook wins (as ``get_state`` is).
Replays (:func:`replay_source`) warn once, one line, when they fall back to 3 or 4, and refuse an
env with none of them; the human page (:func:`views`) shows a blank grey tile there instead. The
expert's steps are framed in red, the agent's in grey.
"""

from __future__ import annotations

import base64
import io
import warnings
from dataclasses import dataclass

import numpy as np

from ask4help.errors import Ask4HelpError

RED = (220, 20, 20)
GREY = (200, 200, 200)
BLANK = np.full((64, 64, 3), 128, dtype=np.uint8)
MIN_SIDE = 96  # an observation image is scaled up (whole pixels) until its shorter side is at least this


class FrameWarning(UserWarning):
    """Frames drawn from a fallback (no rgb_array render). The CLI prints it as one ``warning:`` line."""


@dataclass(frozen=True)
class FrameSource:
    """Where an env's frames come from: ``kind`` (views, render, minigrid, observation) and the
    names of the views it draws, in order, for people (``index.html`` names them)."""

    kind: str
    names: tuple[str, ...]

    @property
    def fallback(self) -> bool:
        return self.kind in ("minigrid", "observation")


VIEWS = FrameSource("views", ("the agent's egocentric view", "the top-down map"))
RENDER = FrameSource("render", ("the env's render() (rgb_array)",))
MINIGRID = FrameSource("minigrid", ("the MiniGrid render (get_frame())",))
OBSERVATION = FrameSource("observation", ("the observation's image",))


def find_hook(env, name: str):
    """The callable ``name`` of ``env`` or of a wrapper below it (``env.env``, ... then
    ``env.unwrapped``; the first that has it wins), or None."""
    seen, layer = set(), env
    while layer is not None and id(layer) not in seen:
        seen.add(id(layer))
        fn = getattr(layer, name, None)
        if callable(fn):
            return fn
        layer = getattr(layer, "env", None)
    fn = getattr(getattr(env, "unwrapped", None), name, None)
    return fn if callable(fn) else None


def _rgb(image) -> np.ndarray | None:
    if image is None or isinstance(image, (str, bytes)):
        return None
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] < 3 or a.size == 0 or not np.issubdtype(a.dtype, np.number):
        return None
    return np.ascontiguousarray(a[..., :3].astype(np.uint8))


def observation_image(obs) -> np.ndarray | None:
    """The observation as an RGB image where it is one (H x W x 3 uint8, or a dict's ``image``),
    scaled up by whole pixels to at least :data:`MIN_SIDE` on its shorter side; else None."""
    if isinstance(obs, dict):
        obs = obs.get("image")
    if not isinstance(obs, np.ndarray) or obs.dtype != np.uint8 or obs.ndim != 3 or obs.shape[2] != 3 or obs.size == 0:
        return None
    k = max(1, -(-MIN_SIDE // min(obs.shape[:2])))
    return np.ascontiguousarray(obs.repeat(k, axis=0).repeat(k, axis=1))


def _render(env) -> np.ndarray | None:
    mode = getattr(env, "render_mode", "rgb_array")
    if mode not in ("rgb_array", None) or not callable(getattr(env, "render", None)):
        return None  # "human" would open a window, "ansi" gives text
    try:
        return _rgb(env.render())
    except Exception:  # noqa: BLE001 - an env without rgb_array rendering (gymnasium raises): nothing from it
        return None


def _minigrid(env, tile_size: int | None) -> np.ndarray | None:
    fn = find_hook(env, "get_frame")
    if fn is None:
        return None
    try:
        return _rgb(fn(tile_size=tile_size) if tile_size else fn())
    except TypeError:  # a get_frame without tile_size
        return _rgb(fn())


def _first(env, obs, tile_size: int | None) -> tuple[FrameSource, np.ndarray, np.ndarray | None] | None:
    """The first source (in this module's order) with a frame of ``env``'s current state, and its views."""
    if find_hook(env, "render_egocentric") and find_hook(env, "render_topdown"):
        return (VIEWS, *draw(VIEWS, env, obs, tile_size))
    for source, frame in (
        (RENDER, lambda: _render(env)),
        (MINIGRID, lambda: _minigrid(env, tile_size)),
        (OBSERVATION, lambda: observation_image(obs)),
    ):
        image = frame()
        if image is not None:
            return source, image, None
    return None


def frame_source(env, obs=None) -> FrameSource | None:
    """The first source of this module's order that gives a frame of ``env`` (at its current
    state, with observation ``obs``); None if none does."""
    found = _first(env, obs, None)
    return None if found is None else found[0]


def draw(source: FrameSource, env, obs=None, tile_size: int | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """``(first view, second view or None)`` of ``env``'s current state from ``source`` (a blank
    tile where the source gives nothing this step)."""
    if source.kind == "views":
        ego, top = find_hook(env, "render_egocentric"), find_hook(env, "render_topdown")
        return _rgb(ego(tile_size)) if tile_size else _rgb(ego()), _rgb(top(tile_size)) if tile_size else _rgb(top())
    image = {
        "render": lambda: _render(env),
        "minigrid": lambda: _minigrid(env, tile_size),
        "observation": lambda: observation_image(obs),
    }[source.kind]()
    return (BLANK if image is None else image), None


def env_name(env) -> str:
    spec = getattr(env, "spec", None)
    return getattr(spec, "id", None) or type(getattr(env, "unwrapped", env)).__name__


def replay_source(env, obs=None) -> FrameSource:
    """The source replays draw ``env`` from: warns once (:class:`FrameWarning`) on a fallback, and
    refuses (one line) an env with nothing to draw."""
    source = frame_source(env, obs)
    name, mode = env_name(env), getattr(env, "render_mode", None)
    if source is None:
        raise Ask4HelpError(
            f"replay: env {name} has no frames to draw: no rgb_array render (render_mode={mode!r}; make it with "
            "render_mode='rgb_array'), no render_egocentric()/render_topdown() or MiniGrid get_frame(), and its "
            "observation is not an image (H x W x 3 uint8, or a dict with one as 'image')"
        )
    if source.fallback:
        warnings.warn(
            FrameWarning(
                f"replay: env {name} gives no rgb_array frames (render_mode={mode!r}); drawing "
                f"{source.names[0]} instead"
            ),
            stacklevel=2,
        )
    return source


def views(env, tile_size: int | None = None, obs=None) -> tuple[np.ndarray, np.ndarray | None]:
    """``(egocentric or only view, top-down map or None)`` RGB images of ``env``'s current state, from
    the first source that has one (a blank grey tile if none does)."""
    found = _first(env, obs, tile_size)
    return (BLANK, None) if found is None else found[1:]


def _framed(image: np.ndarray, colour, width: int) -> np.ndarray:
    h, w, _ = image.shape
    out = np.empty((h + 2 * width, w + 2 * width, 3), dtype=np.uint8)
    out[:] = colour
    out[width : width + h, width : width + w] = image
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


__all__ = [
    "BLANK",
    "FrameSource",
    "FrameWarning",
    "composed",
    "draw",
    "env_name",
    "find_hook",
    "frame_source",
    "observation_image",
    "png_bytes",
    "png_data_url",
    "replay_source",
    "views",
]
