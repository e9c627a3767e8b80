"""MiniWorld, imported headless: pyglet renders through EGL (Mesa's software rasteriser on a machine
without a GPU), with no display and no window.

Every module of the task imports MiniWorld through this one, so ``pyglet.options["headless"]`` is
set before pyglet opens anything. The Debian packages Mesa's EGL needs (``libegl1``,
``libegl-mesa0``, ``libgl1``, ``libgl1-mesa-dri``, ``libglu1-mesa``) are installed by ``make test``.

MiniWorld's ``Texture.load`` (used for room textures and mesh materials alike) is replaced by one
that makes the same GL texture but reads the PNG with Pillow: MiniWorld's converts the pixels
through pyglet's pure-Python format conversion, measured at 2.4 s per texture here (about a minute
per process for the textures of the houses and meshes); Pillow takes milliseconds.

Mesa's llvmpipe rasterises with worker threads by default, and threads do not survive ``fork``:
a process forked after the parent rendered (``sweep --workers``, ``calibrate --workers``) hung on
its first frame. ``LP_NUM_THREADS=0`` (unless the user set it) rasterises in the rendering thread
itself; at 80x60 that was about as fast on one core (747 and 625 steps/s against 740 and 743 with
threads, measured here while training used both cores: within the noise), and each
of our rendering processes runs on one core anyway.

Mesa's shader disk cache (``~/.cache/mesa_shader_cache``) writes through a background thread of
the process that opened the display, which pyglet does at import: a forked worker that compiled a
shader the cache did not hold yet waited forever for that thread (``calibrate --workers 2`` on a
fresh machine hung in its workers' first frame; with a warm cache it ran). ``MESA_SHADER_CACHE_DISABLE``
(unless the user set it) turns the cache off: our few fixed-function shaders compile in
milliseconds (a scene's 536 frames took 1.81 s without the cache and 1.90 s with it, measured here).
"""

from __future__ import annotations

import os

os.environ.setdefault("LP_NUM_THREADS", "0")  # before Mesa starts (module docstring)
os.environ.setdefault("MESA_SHADER_CACHE_DISABLE", "true")  # forked workers (module docstring)

import pyglet  # noqa: E402

pyglet.options["headless"] = True

from miniworld import entity, miniworld, opengl  # noqa: E402
from miniworld import math as mw_math  # noqa: E402
from pyglet import gl  # noqa: E402


class _GLTexture:
    """What MiniWorld needs of a pyglet texture: target, id, width, height."""

    def __init__(self, tex_id: int, width: int, height: int):
        self.target, self.id, self.width, self.height = gl.GL_TEXTURE_2D, tex_id, width, height


def _load_with_pillow(cls, tex_path: str) -> _GLTexture:
    """MiniWorld's ``Texture.load`` (the same GL texture: RGB, mipmaps, trilinear filtering), with the
    PNG read by Pillow (module docstring). Needs a current GL context."""
    import numpy as np
    from PIL import Image

    with Image.open(tex_path) as img:
        rgba = np.ascontiguousarray(np.asarray(img.convert("RGBA"))[::-1])  # GL rows run bottom-up
    h, w = rgba.shape[:2]
    tex_id = gl.GLuint()
    gl.glGenTextures(1, tex_id)
    gl.glEnable(gl.GL_TEXTURE_2D)
    gl.glBindTexture(gl.GL_TEXTURE_2D, tex_id)
    gl.glTexImage2D(gl.GL_TEXTURE_2D, 0, gl.GL_RGB, w, h, 0, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, rgba.ctypes.data)
    gl.glHint(gl.GL_GENERATE_MIPMAP_HINT, gl.GL_NICEST)
    gl.glGenerateMipmap(gl.GL_TEXTURE_2D)
    gl.glTexParameteri(gl.GL_TEXTURE_2D, gl.GL_TEXTURE_MAG_FILTER, gl.GL_LINEAR)
    gl.glTexParameteri(gl.GL_TEXTURE_2D, gl.GL_TEXTURE_MIN_FILTER, gl.GL_LINEAR_MIPMAP_LINEAR)
    gl.glBindTexture(gl.GL_TEXTURE_2D, 0)
    return _GLTexture(tex_id.value, w, h)


miniworld_texture_load = opengl.Texture.load  # MiniWorld's own (the tests compare the two)
opengl.Texture.load = classmethod(_load_with_pillow)

__all__ = ["entity", "miniworld", "mw_math", "opengl"]
