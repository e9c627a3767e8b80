"""A MiniWorld world that can hold any house of the task, rebuilt in place when the scene changes.

``HouseWorld`` is a ``miniworld.MiniWorldEnv`` whose world is a :class:`~.houses.House`: MiniWorld's
rectangular rooms (textured walls, floor and ceiling), rooms joined by MiniWorld portals (the
doorways), and MiniWorld entities (the target objects and the furniture). Collisions, rendering and
the top-down view are MiniWorld's own. What is written here, and why:

* ``__init__`` sets up what ``MiniWorldEnv.__init__`` does (the hidden GL context, the frame buffers)
  without its final ``reset()``, which would generate a world before any house is chosen.
* :meth:`build` replaces the world (MiniWorld generates a world only inside ``reset``).
* The static scene is compiled into a display list of its own (``glGenLists``): MiniWorld always uses
  list number 1, and the GL contexts of a process share their objects, so two envs in one process
  would draw each other's house.

The agent stands on the lattice: cell ``(i, j)``'s centre is ``((i + 0.5) s, (j + 0.5) s)`` in
MiniWorld's ``(x, z)`` for step ``s``; heading ``h`` is MiniWorld's direction ``h * 90`` degrees
(``h = 0`` looks along +x, ``1`` along -z, ``2`` along -x, ``3`` along +z).
"""

from __future__ import annotations

import math

import numpy as np
from pyglet import gl

from ask4help.config import House3DConfig, Nav3DConfig
from ask4help.envs.objectnav3d.categories import make_furniture, make_target
from ask4help.envs.objectnav3d.gl import entity, miniworld, opengl
from ask4help.envs.objectnav3d.houses import House

# lattice steps (di, dj) of the headings 0..3 (MiniWorld's dir_vec is (cos d, 0, -sin d))
HEADING_STEPS = np.array([(1, 0), (0, -1), (-1, 0), (0, 1)])


def horizontal_fov(nav: Nav3DConfig) -> float:
    """The camera's horizontal field of view in degrees (from the vertical one and the frame aspect)."""
    aspect = nav.frame_width / nav.frame_height
    return math.degrees(2 * math.atan(aspect * math.tan(math.radians(nav.fov_y) / 2)))


class HouseWorld(miniworld.MiniWorldEnv):
    """A MiniWorld env holding one house at a time (see the module docstring)."""

    def __init__(
        self,
        nav: Nav3DConfig = Nav3DConfig(),
        house_cfg: House3DConfig = House3DConfig(),
        render_mode: str | None = None,
    ):
        import pyglet

        self.nav, self.house_cfg = nav, house_cfg
        self.params = miniworld.DEFAULT_PARAMS.no_random()
        self.domain_rand = False
        self.max_episode_steps = 1 << 30
        self.render_mode = render_mode
        self.view = "top"
        self.window = None
        self.shadow_window = pyglet.window.Window(width=1, height=1, visible=False)
        gl.glEnable(gl.GL_DEPTH_TEST)
        gl.glEnable(gl.GL_CULL_FACE)
        self.obs_fb = opengl.FrameBuffer(nav.frame_width, nav.frame_height, 1)
        self.vis_fb = opengl.FrameBuffer(nav.map_size, nav.map_size, 1)
        self._people_fbs: dict = {}  # frame buffers of the views for people, by size
        self._list_id = int(gl.glGenLists(1))
        self.house: House | None = None

    # ------------------------------------------------------------------ the house
    def build(self, house: House) -> None:
        """Replace the world with ``house`` (no-op when it is already built)."""
        if self.house == house:
            return
        self.shadow_window.switch_to()
        self.agent = self._new_agent()
        self.entities, self.rooms, self.wall_segs = [], [], []
        self.build_rooms(house)
        for x, z, category, d in house.objects:
            self._add(make_target(category), x, z, d)
        for x, z, kind, d in house.furniture:
            self._add(make_furniture(kind), x, z, d)
        self.params.sample_many(None, self, ["sky_color", "light_pos", "light_color", "light_ambient"])
        s = self.nav.step
        self.light_pos = [house.width * s / 2, self.house_cfg.wall_height, house.depth * s / 2]
        self.max_forward_step = s
        self.min_x, self.max_x = 0.0, house.width * s
        self.min_z, self.max_z = 0.0, house.depth * s
        self._render_static()
        self.house = house

    def build_rooms(self, house: House) -> None:
        """The rooms and doorways of ``house`` (and MiniWorld's wall segments for collisions)."""
        s = self.nav.step
        rooms = [
            self.add_rect_room(
                min_x=r.x0 * s,
                max_x=r.x1 * s,
                min_z=r.z0 * s,
                max_z=r.z1 * s,
                wall_height=self.house_cfg.wall_height,
                wall_tex=r.wall_tex,
                floor_tex=r.floor_tex,
                ceil_tex=r.ceil_tex,
            )
            for r in house.rooms
        ]
        half = self.house_cfg.door_width / 2
        for door in house.doors:
            a, b = rooms[door.room_a], rooms[door.room_b]
            lo, hi = door.centre * s - half, door.centre * s + half
            if door.vertical:  # a wall x = const: the doorway spans z
                self.connect_rooms(a, b, min_z=lo, max_z=hi)
            else:
                self.connect_rooms(a, b, min_x=lo, max_x=hi)
        self._gen_static_data()

    def _new_agent(self) -> entity.Agent:
        agent = entity.Agent()
        agent.randomize(self.params, None)  # MiniWorld's camera defaults, then ours
        agent.cam_height = self.nav.camera_height
        agent.cam_fov_y = self.nav.fov_y
        agent.radius = self.nav.agent_radius
        agent.pos = np.zeros(3)
        agent.dir = 0.0
        return agent

    def _add(self, ent, x: float, z: float, d: float) -> None:
        ent.randomize(self.params, None)
        ent.pos = np.array([x, 0.0, z])
        ent.dir = float(d)
        self.entities.append(ent)

    # ------------------------------------------------------------------ the lattice
    def lattice_pos(self, i: int, j: int) -> np.ndarray:
        s = self.nav.step
        return np.array([(i + 0.5) * s, 0.0, (j + 0.5) * s])

    def place(self, i: int, j: int, heading: int) -> None:
        """Put the agent at lattice cell ``(i, j)`` with heading 0..3 (exact coordinates)."""
        self.agent.pos = self.lattice_pos(i, j)
        self.agent.dir = heading * math.pi / 2

    def free_lattice(self) -> np.ndarray:
        """(W, D) bool: the cells whose centre the agent can stand on: inside a room
        (``Room.point_inside``) and clear by MiniWorld's ``intersect`` (its collision circle against
        the wall segments and every entity's circle)."""
        house = self.house
        free = np.zeros((house.width, house.depth), dtype=bool)
        for i in range(house.width):
            for j in range(house.depth):
                pos = self.lattice_pos(i, j)
                free[i, j] = any(r.point_inside(pos) for r in self.rooms) and not self.intersect(
                    self.agent, pos, self.agent.radius
                )
        return free

    # ------------------------------------------------------------------ rendering
    def _render_static(self):
        """MiniWorld's ``_render_static`` into this world's own display list (module docstring)."""
        gl.glDeleteLists(self._list_id, 1)
        self._list_id = int(gl.glGenLists(1))
        gl.glNewList(self._list_id, gl.GL_COMPILE)
        gl.glLightfv(gl.GL_LIGHT0, gl.GL_POSITION, (gl.GLfloat * 4)(*self.light_pos + [1]))
        gl.glLightfv(gl.GL_LIGHT0, gl.GL_AMBIENT, (gl.GLfloat * 4)(*self.light_ambient))
        gl.glLightfv(gl.GL_LIGHT0, gl.GL_DIFFUSE, (gl.GLfloat * 4)(*self.light_color))
        gl.glEnable(gl.GL_LIGHTING)
        gl.glEnable(gl.GL_LIGHT0)
        gl.glShadeModel(gl.GL_SMOOTH)
        gl.glEnable(gl.GL_COLOR_MATERIAL)
        gl.glColorMaterial(gl.GL_FRONT_AND_BACK, gl.GL_AMBIENT_AND_DIFFUSE)
        gl.glEnable(gl.GL_TEXTURE_2D)
        for room in self.rooms:
            room._render()
        for ent in self.entities:
            ent.render()
        gl.glEndList()

    def _render_world(self, frame_buffer, render_agent):
        gl.glCallList(self._list_id)
        if render_agent:
            self.agent.render()
        return frame_buffer.resolve()

    def render_frame(self) -> np.ndarray:
        """The agent's RGB camera frame (frame_height, frame_width, 3) uint8."""
        return self.render_obs(self.obs_fb)

    def _frame_buffer(self, width: int, height: int):
        """A frame buffer of this size for the views for people (made once per size)."""
        key = (int(width), int(height))
        if key not in self._people_fbs:
            self._people_fbs[key] = opengl.FrameBuffer(*key, 1)
        return self._people_fbs[key]

    def render_topdown(self, tile_size: int | None = None) -> np.ndarray:
        """Top-down RGB map of the house (MiniWorld's top view: floors, objects, furniture, the agent
        as a red triangle), with the walls drawn in dark grey (seen from above they have no area).
        ``map_size`` pixels a side, or ``tile_size`` pixels per lattice cell (as the grid tasks' maps)."""
        fb = self.vis_fb
        if tile_size:
            side = int(tile_size) * max(self.house.width, self.house.depth)
            fb = self._frame_buffer(side, side)
        img, scale = self.render_top_view(fb, render_agent=True, return_scale=True)
        img = np.array(img)
        h, w = img.shape[:2]
        for (x0, _, z0), (x1, _, z1) in np.asarray(self.wall_segs):
            n = 2 + int(max(abs(x1 - x0) * scale["x_scale"], abs(z1 - z0) * scale["z_scale"]))
            t = np.linspace(0.0, 1.0, n)
            px = np.round((x0 + t * (x1 - x0)) * scale["x_scale"] + scale["x_offset"]).astype(int)
            pz = np.round((z0 + t * (z1 - z0)) * scale["z_scale"] + scale["z_offset"]).astype(int)
            for dx in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    img[np.clip(pz + dz, 0, h - 1), np.clip(px + dx, 0, w - 1)] = (40, 40, 40)
        return img

    def render_egocentric(self, tile_size: int | None = None) -> np.ndarray:
        """The agent's camera at a size a person can read (the same camera as the observation):
        ``10 x tile_size`` pixels wide (default 32: 320 x 240)."""
        width = 10 * int(tile_size or 32)
        height = round(width * self.nav.frame_height / self.nav.frame_width)
        return self.render_obs(self._frame_buffer(width, height))

    def close(self):
        if getattr(self, "shadow_window", None) is not None:
            self.shadow_window.switch_to()
            gl.glDeleteLists(self._list_id, 1)
            self.shadow_window.close()
            self.shadow_window = None
        super().close()

    def _gen_world(self):  # MiniWorld's hook; build() makes the world from a house
        raise NotImplementedError("HouseWorld.build makes the world from a House")


__all__ = ["HEADING_STEPS", "HouseWorld", "horizontal_fov"]
