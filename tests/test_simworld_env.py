"""The gymnasium environment: registered, passes gymnasium's checker, drives and sees."""
import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import simworld  # noqa: F401  (registers simworld/StreetDrive-v0)


def test_street_drive_env():
    env = gym.make("simworld/StreetDrive-v0", world="tiny", resolution=(96, 72), depth=True)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3, options={"condition": "night", "start": 10.0})
    assert obs["left"].shape == (72, 96, 3) and obs["depth_right"].dtype == np.float32
    dark = obs["left"].mean()
    p0 = info["pose"][:3, 3].copy()
    total = 0.0
    for _ in range(25):
        obs, reward, terminated, truncated, info = env.step([0.0, 0.6])
        total += reward
    assert not terminated and total > 3.0  # drove forward along the route
    assert np.linalg.norm(info["pose"][:3, 3] - p0) > 3.0
    obs, info = env.reset(seed=3, options={"condition": "summer-sun", "start": 10.0})
    assert obs["left"].mean() > dark + 20  # daylight is brighter than night at the same place
    env.close()
