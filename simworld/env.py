"""`simworld/StreetDrive-v0`: drive the world's car yourself and get stereo images back.

    import gymnasium as gym, simworld
    env = gym.make("simworld/StreetDrive-v0", world="tiny", resolution=(320, 240), depth=True)
    obs, info = env.reset(seed=0, options={"condition": "night"})
    obs, reward, terminated, truncated, info = env.step([0.0, 0.5])   # steering, throttle
    info["pose"]  # 4x4 left camera -> world (local NED metres)

Actions: steering in [-1, 1] (full lock is 0.5 rad, positive to the right) and throttle in
[-1, 1] (target speed = throttle x max_speed; negative reverses). Reward: metres of progress
along the route. Terminates when the car leaves the road.

Observations: "left", "right" (H x W x 3 uint8); with `depth=True` "depth_left", "depth_right"
(float32 metres, 0 = nothing); with `voxels=` a GT-structure grid "voxels" (float32, the
`core.voxels.GridSpec` shape): the simulator's depth of the last `keyframes` steps, transient
objects left out, voxelized by `core.voxels.voxelize` in the box at the left camera. `voxels`
takes a kind ("bo", "so", "ptc"), a dict of GridSpec keys or a GridSpec. info: "pose",
"pose_right", "K", "time", "speed", "route_s", "lateral", "condition" (a spec that reproduces
it), "world", "world_seed".

Domain randomisation: `condition` and `world` take one name or a list to draw from per episode;
`randomize` (a name in scenes/randomize, a TOML path, a dict or a `simworld.randomize.
Randomization`) draws the condition's keys from ranges, and the world from recipes and seeds.
`reset(options=...)` takes "condition", "world", "randomize" (for this episode) and "start"
(metres along the route). The same seed and actions give the same observations, byte for byte.

Any number of environments may live in one process (each has its own EGL context and pybullet
client), in `gymnasium.vector.SyncVectorEnv` or `AsyncVectorEnv`; `close()` is idempotent.
"""

import collections
import dataclasses
import functools
import os

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from core import frames
from core.config import Range, range_of
from core.errors import ConfigError
from core.frames import backproject, index_intrinsics
from core.voxels import GridSpec, voxelize

from . import conditions as C
from . import randomize as Rz
from . import recipe as Rc
from . import world as W
from .camera import ZFAR
from .generate import GenerateConfig

OPTIONS = ("condition", "world", "randomize", "start")
STEP_SECONDS = Range(0.0, 60.0, open_lo=True)  # simulated at 120 Hz: a longer step is a long wait
MAX_SPEED = Range(0.0, 100.0, open_lo=True)  # m/s
START = Range(-1e7, 1e7)  # metres along the route (wrapping round the loop)


@functools.lru_cache(maxsize=4)
def _world(path, seed):
    """A recipe's world (its seed replaced unless None), built once per process and shared by its
    environments (read-only): a build takes seconds, a randomised reset should not."""
    recipe = Rc.load(path)
    return W.build(recipe if seed is None else dataclasses.replace(recipe, seed=seed))


def _names(value, what):
    names = [value] if isinstance(value, (str, os.PathLike)) else list(value)
    if not names:
        raise ConfigError(f"StreetDrive-v0: {what}: give at least one")
    return [str(n) for n in names]


def _grid_spec(voxels):
    try:
        if isinstance(voxels, GridSpec):
            return voxels
        return GridSpec(
            **dict({"kind": voxels} if isinstance(voxels, str) else voxels, source="gt")
        )
    except (TypeError, ValueError) as e:
        raise ConfigError(f"StreetDrive-v0: voxels={voxels!r}: {e}") from None


class StreetDriveEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        world="tiny",
        condition="summer-sun",
        randomize=None,
        resolution=(160, 120),
        depth=False,
        voxels=None,
        step_seconds=0.1,
        max_speed=12.0,
        render_mode=None,
    ):
        self.worlds = _names(world, "world")
        for w in self.worlds:
            Rc.load(w)  # a wrong recipe fails here, not at the first reset
        self.conditions = _names(condition, "condition")
        for c in self.conditions:
            C.get(c)
        self.randomize = None if randomize is None else Rz.load(randomize)
        try:
            self.W, self.H = (int(v) for v in resolution)
        except (TypeError, ValueError):
            raise ConfigError(
                f"StreetDrive-v0: resolution {resolution!r} is not (width, height)"
            ) from None
        range_of(GenerateConfig, "resolution").check((self.W, self.H), "StreetDrive-v0: resolution")
        STEP_SECONDS.check(step_seconds, "StreetDrive-v0: step_seconds")
        MAX_SPEED.check(max_speed, "StreetDrive-v0: max_speed")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ConfigError(
                f"StreetDrive-v0: render_mode {render_mode!r} is not one of "
                f"{', '.join(self.metadata['render_modes'])}"
            )
        self.with_depth = depth
        self.grid = None if voxels is None else _grid_spec(voxels)
        self.step_seconds, self.max_speed = step_seconds, max_speed
        self.render_mode = render_mode
        img = spaces.Box(0, 255, (self.H, self.W, 3), np.uint8)
        obs = {"left": img, "right": img}
        if depth:
            d = spaces.Box(0.0, ZFAR, (self.H, self.W), np.float32)  # metres, 0 = nothing
            obs.update(depth_left=d, depth_right=d)
        if self.grid is not None:
            # GT depth on a pixel lattice (as recon.gt samples it): about 80 x 60 points at any size
            stride = max(1, self.W // 80)
            self._lattice = np.mgrid[
                stride // 2 : self.H : stride, stride // 2 : self.W : stride
            ].reshape(2, -1)
            most = (
                1.0
                if self.grid.kind == "bo"
                else float(self._lattice.shape[1] * self.grid.keyframes)
            )
            obs["voxels"] = spaces.Box(
                0.0, most, self.grid.shape, np.float32
            )  # most: every point in one voxel
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(
            np.array([-1.0, -1.0], np.float32), np.array([1.0, 1.0], np.float32)
        )
        self._renderer = self._vehicle = self._key = self._last = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        # the renderer (EGL) and the physics (pybullet) load in the process that steps
        from .render import StereoRenderer
        from .vehicle import Vehicle

        options = dict(options or {})
        unknown = sorted(set(options) - set(OPTIONS))
        if unknown:
            raise ConfigError(
                f"StreetDrive-v0: unknown reset option(s) {', '.join(unknown)}; "
                f"known: {', '.join(OPTIONS)}"
            )
        rnd = self.randomize if options.get("randomize") is None else Rz.load(options["randomize"])
        rnd = rnd or Rz.Randomization()  # empty: draws from the constructor's lists alone
        rng = self.np_random
        world, world_seed = (
            (options["world"], None) if "world" in options else rnd.draw_world(rng, self.worlds)
        )
        spec = (
            options["condition"]
            if "condition" in options
            else rnd.draw_condition(rng, self.conditions)
        )
        cond = C.get(spec)
        path = str(Rc.resolve(world))
        self.world = _world(path, world_seed)
        render_seed = int(rng.integers(1 << 31))
        key = (path, world_seed, spec, render_seed)
        if self._key != key:  # a new scene on the same GL context
            gl = self._renderer.renderer if self._renderer is not None else None
            self._renderer = StereoRenderer(
                self.world, cond, self.W, self.H, seed=render_seed, gl=gl
            )
            self._key = key
        self._condition = dict(
            condition=spec, world=self.world.recipe.name, world_seed=self.world.recipe.seed
        )
        if self._vehicle is not None:
            self._vehicle.close()
        self.route = self.world.route(float(rng.uniform(-0.4, 0.4)))
        if "start" in options:
            START.check(options["start"], "StreetDrive-v0: start")
            start = float(options["start"])
        else:
            start = float(rng.uniform(0, self.route.length))
        self._vehicle = Vehicle(self.route, start)
        self._frame = 0
        if self.grid is not None:
            self._points = collections.deque(maxlen=self.grid.keyframes)
        return self._observe(0.0)

    def step(self, action):
        if self._vehicle is None:
            raise gym.error.ResetNeeded(
                "StreetDrive-v0: call reset() before step() (and after close())"
            )
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        s0 = self._vehicle.s
        lat = self._vehicle.advance(0.5 * a[0], a[1] * self.max_speed, self.step_seconds)
        self._frame += 1
        obs, info = self._observe(lat)
        terminated = abs(lat) > self.world.road_half_width + self.world.recipe.roads.lane_width / 2
        return obs, float(self._vehicle.s - s0), bool(terminated), False, info

    def _observe(self, lat):
        V, v, w = self._vehicle.state()
        T = V @ frames.T_VEHICLE_CAMERA
        out = self._renderer.render(T, frame=self._frame, speed=v, yaw_rate=w)
        obs = {"left": out["left"], "right": out["right"]}
        if self.with_depth:
            obs.update(depth_left=out["depth_left"], depth_right=out["depth_right"])
        if self.grid is not None:
            obs["voxels"] = self._voxels(out, T)
        self._last = out["left"]
        info = dict(
            pose=T,
            pose_right=T @ self._renderer.T_lr,
            K=self._renderer.K.copy(),
            time=self._vehicle.t,
            speed=v,
            route_s=float(self._vehicle.s),
            lateral=float(lat),
            **self._condition,
        )
        return obs, info

    def _voxels(self, out, T):
        """The GT structure around the car: the left depth of the last `keyframes` steps on the
        pixel lattice, transient objects left out, in the world frame, voxelized at the camera."""
        v, u = self._lattice
        z = out["depth_left"][v, u].astype(np.float64)
        ok = (z > 0) & ~out["mask_left"][v, u]
        xy = np.stack([u[ok], v[ok]], 1).astype(np.float64)
        self._points.append(
            backproject(index_intrinsics(self._renderer.K), xy, z[ok]) @ T[:3, :3].T + T[:3, 3]
        )
        g = self.grid
        return voxelize(np.concatenate(self._points), T, g.kind, g.box, g.shape)

    def render(self):
        return self._last if self.render_mode == "rgb_array" else None

    def close(self):
        if self._vehicle is not None:
            self._vehicle.close()
            self._vehicle = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = self._key = None
