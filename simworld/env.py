"""`simworld/StreetDrive-v0`: drive the world's car yourself and get stereo images back.

    import gymnasium as gym, simworld
    env = gym.make("simworld/StreetDrive-v0", world="tiny", resolution=(320, 240), depth=True)
    obs, info = env.reset(seed=0, options={"condition": "night"})
    obs, reward, terminated, truncated, info = env.step([0.0, 0.5])   # steering, throttle
    info["pose"]  # 4x4 left camera -> world (local NED metres)

Actions: steering in [-1, 1] (full lock is 0.5 rad, positive to the right) and throttle in
[-1, 1] (target speed = throttle x max_speed; negative reverses). Reward: metres of progress
along the route. Terminates when the car leaves the road.
"""
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import conditions as C
from . import recipe as Rc


class StreetDriveEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, world="tiny", condition="summer-sun", resolution=(160, 120), depth=False,
                 step_seconds=0.1, max_speed=12.0, render_mode=None):
        from . import world as W
        from .render import ZFAR
        self.recipe = Rc.load(world)
        self.world = W.build(self.recipe)
        self.default_condition = condition
        self.W, self.H = resolution
        self.with_depth = depth
        self.step_seconds, self.max_speed = step_seconds, max_speed
        self.render_mode = render_mode
        img = spaces.Box(0, 255, (self.H, self.W, 3), np.uint8)
        obs = {"left": img, "right": img}
        if depth:
            d = spaces.Box(0.0, ZFAR, (self.H, self.W), np.float32)  # metres, 0 = nothing
            obs.update(depth_left=d, depth_right=d)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Box(np.array([-1.0, -1.0], np.float32), np.array([1.0, 1.0], np.float32))
        self._gl = self._renderer = self._vehicle = None
        self._condition = None
        self._last = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        from .render import StereoRenderer
        from .vehicle import Vehicle
        options = options or {}
        name = options.get("condition", self.default_condition) if isinstance(options, dict) else str(options)
        cond = C.get(name)
        render_seed = int(self.np_random.integers(1 << 31))
        if self._renderer is None or self._condition != (name, render_seed):
            if self._renderer is not None:
                self._gl = self._renderer.renderer  # one EGL context per process: keep it
            self._renderer = StereoRenderer(self.world, cond, self.W, self.H, seed=render_seed, gl=self._gl)
            self._condition = (name, render_seed)
        if self._vehicle is not None:
            self._vehicle.close()
        offset = float(self.np_random.uniform(-0.4, 0.4))
        self.route = self.world.route(offset)
        start = float(options.get("start", self.np_random.uniform(0, self.route.length))) \
            if isinstance(options, dict) else float(self.np_random.uniform(0, self.route.length))
        self._vehicle = Vehicle(self.route, start)
        self._frame = 0
        return self._observe(0.0)

    def step(self, action):
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        s0 = self._vehicle.s
        lat = self._vehicle.advance(0.5 * a[0], a[1] * self.max_speed, self.step_seconds)
        self._frame += 1
        obs, info = self._observe(lat)
        terminated = abs(lat) > self.world.road_half_width + self.world.recipe.roads.lane_width / 2
        return obs, float(self._vehicle.s - s0), bool(terminated), False, info

    def _observe(self, lat):
        from . import frames
        V, v, w = self._vehicle.state()
        T = V @ frames.T_VEHICLE_CAMERA
        out = self._renderer.render(T, frame=self._frame, speed=v, yaw_rate=w)
        obs = {"left": out["left"], "right": out["right"]}
        if self.with_depth:
            obs.update(depth_left=out["depth_left"], depth_right=out["depth_right"])
        self._last = out["left"]
        info = dict(pose=T, pose_right=T @ self._renderer.T_lr, K=self._renderer.K.copy(), time=self._vehicle.t,
                    speed=v, route_s=float(self._vehicle.s), lateral=float(lat), condition=self._condition[0])
        return obs, info

    def render(self):
        return self._last

    def close(self):
        if self._vehicle is not None:
            self._vehicle.close()
            self._vehicle = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
