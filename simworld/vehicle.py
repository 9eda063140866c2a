"""The vehicle: pybullet's racecar (scaled to a car's size) in DIRECT mode, on a flat ground
plane, steered along the route by pure pursuit with a speed profile (slower in turns, stops at
traffic lights). Pybullet's frame is x north, y west, z up; the world is north-east-down.
"""

import math

import numpy as np
import pybullet
import pybullet_data

from core import frames
from core.errors import StructVPRError

from .camera import CAMERA_HEIGHT

SCALE = 4.0  # racecar.urdf is 1:10; x4 gives a 1.3 m wheelbase
WHEEL_RADIUS = 0.05 * SCALE
WHEELBASE = 0.325 * SCALE
WHEELS, STEERING = (2, 3, 5, 7), (4, 6)
CHASSIS_MASS = 60.0
MAX_TORQUE = 12.0  # N m per wheel: about 3 m/s^2 for the 62 kg car
F = np.diag([1.0, -1.0, -1.0])  # pybullet (x north, y west, z up) <-> NED, and body flu <-> frd


class Vehicle:
    """Drives one traversal. `lane_offset` shifts the path to the left (metres), `speed` is the
    cruise speed (m/s), `stops` is [(arc length, seconds)] where it waits."""

    def __init__(self, route, start_s=0.0, speed=8.0, stops=(), lateral_accel=2.5, dt=1 / 120):
        self.route, self.speed, self.stops = route, speed, sorted(stops)
        self.lat_acc, self.dt = lateral_accel, dt
        self.client = pybullet.connect(pybullet.DIRECT)
        c = self.client
        pybullet.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        pybullet.setGravity(0, 0, -9.81, physicsClientId=c)
        pybullet.setTimeStep(dt, physicsClientId=c)
        # an infinite ground plane (plane.urdf is a 200 m box: cars drive off its edge)
        ground = pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=c)
        pybullet.createMultiBody(0, ground, physicsClientId=c)
        xy, h = route.at(start_s)
        q = pybullet.getQuaternionFromEuler([0, 0, -h])
        self.car = pybullet.loadURDF(
            "racecar/racecar.urdf",
            [xy[0], -xy[1], 0.05 * SCALE],
            q,
            globalScaling=SCALE,
            physicsClientId=c,
        )
        # a heavier chassis: the scaled 1:10 model is light and top-heavy enough to flip braking
        pybullet.changeDynamics(self.car, 1, mass=CHASSIS_MASS, physicsClientId=c)
        for j in range(pybullet.getNumJoints(self.car, physicsClientId=c)):  # free-rolling joints
            pybullet.setJointMotorControl2(
                self.car, j, pybullet.VELOCITY_CONTROL, force=0, physicsClientId=c
            )
        self.s = start_s  # progress along the route (unwrapped)
        self.t = 0.0
        self.waited = {}

    def state(self):
        """(T_world_vehicle 4x4 NED / RobotCar vehicle frame at camera height, speed m/s, yaw
        rate rad/s)."""
        pos, q = pybullet.getBasePositionAndOrientation(self.car, physicsClientId=self.client)
        lin, ang = pybullet.getBaseVelocity(self.car, physicsClientId=self.client)
        Rpb = np.array(pybullet.getMatrixFromQuaternion(q)).reshape(3, 3)
        T = np.eye(4)
        T[:3, :3] = F @ Rpb @ F
        T[:3, 3] = [pos[0], -pos[1], -CAMERA_HEIGHT]
        return T, float(np.hypot(lin[0], lin[1])), float(-ang[2])

    def _target_speed(self):
        r = self.route
        ahead = self.s + np.arange(0.0, 30.0, 2.0)
        idx = np.searchsorted(r.s, np.mod(ahead, r.length), side="right") - 1
        k = np.abs(r.curvature[idx]).max()
        v = min(self.speed, math.sqrt(self.lat_acc / max(k, 1e-6)))
        for s_stop, wait in self.stops:
            gap = s_stop - self.s
            if gap < -1.0 or self.waited.get(s_stop, 0.0) >= wait:
                continue
            if gap < 0.5:
                self.waited[s_stop] = self.waited.get(s_stop, 0.0) + self.dt
                return 0.0
            v = min(v, math.sqrt(2 * 1.5 * gap) * 0.9)  # brake at 1.5 m/s^2
        return v

    def step(self):
        c = self.client
        T, v, _ = self.state()
        x, y = T[0, 3], T[1, 3]
        heading = math.atan2(T[1, 0], T[0, 0])
        self._progress(T)
        look = max(4.0, 0.9 * v)
        (tx, ty), _ = self.route.at(self.s + look)
        alpha = math.atan2(ty - y, tx - x) - heading
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        steer = math.atan2(2 * WHEELBASE * math.sin(alpha), look)  # positive = to the right (NED)
        self.actuate(steer, self._target_speed(), v)
        pybullet.stepSimulation(physicsClientId=c)
        self.t += self.dt

    def actuate(self, steer, vt, v):
        """Steering angle (radians, positive to the right) and target speed (m/s) at speed v."""
        c = self.client
        for j in STEERING:
            pybullet.setJointMotorControl2(
                self.car,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=-steer,
                force=50 * SCALE,
                physicsClientId=c,
            )
        brake = vt < v - 0.5
        for j in WHEELS:
            pybullet.setJointMotorControl2(
                self.car,
                j,
                pybullet.VELOCITY_CONTROL,
                targetVelocity=vt / WHEEL_RADIUS,
                force=MAX_TORQUE * (1.6 if brake else 1.0),
                physicsClientId=c,
            )

    def advance(self, steer, vt, seconds):
        """Manual driving (the gymnasium environment): hold the controls for `seconds`."""
        for _ in range(max(1, int(round(seconds / self.dt)))):
            T, v, _ = self.state()
            self.actuate(steer, vt, v)
            pybullet.stepSimulation(physicsClientId=self.client)
            self.t += self.dt
        return self._progress(self.state()[0])

    def _progress(self, T):
        """Updates the (unwrapped) arc length from the pose; returns the lateral offset (left +)."""
        L = self.route.length
        s, lat = self.route.project(T[:2, 3], s_hint=self.s % L)
        self.s += (s - self.s % L + L / 2) % L - L / 2
        return lat

    def drive(self, n_frames, spacing):
        """Yields (time s, T_world_camera, speed, yaw rate, lateral offset from the path) every
        `spacing` metres of route progress, `n_frames` times."""
        start, k, steps = self.s, 0, 0
        limit = int(
            (n_frames * spacing / 1.0 + 60.0 * (len(self.stops) + 1)) / self.dt
        )  # stuck: fail, not hang
        while k < n_frames:
            if self.s - start >= k * spacing:
                T, v, w = self.state()
                lat = self._progress(T)
                yield self.t, T @ frames.T_VEHICLE_CAMERA, v, w, lat
                k += 1
            self.step()  # at least one step between frames: timestamps strictly increase
            steps += 1
            if steps > limit:
                raise StructVPRError(
                    f"the simulated vehicle made no progress at s = {self.s:.1f} m "
                    f"of the route (a turn too tight for the controller?)"
                )

    def close(self):
        pybullet.disconnect(self.client)
