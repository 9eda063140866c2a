"""The gymnasium environment: gymnasium's checker (render included), driving and seeing, many
environments per process in any order, vector environments (in-process and worker processes),
the same bytes from the same seed and actions wherever the environment runs, the GT voxel grid."""

import functools
import gc
import multiprocessing

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv

import simworld  # noqa: F401  (registers simworld/StreetDrive-v0)
from core.errors import ConfigError, StructVPRError
from simworld import gl
from simworld.env import StreetDriveEnv

# gymnasium's checks (check_env, and the passive checker gym.make wraps every environment in)
# only warn about an observation outside its space, a wrong dtype or shape: here they fail
pytestmark = pytest.mark.filterwarnings("error")

SMALL = dict(world="tiny", resolution=(64, 48))
make = functools.partial(gym.make, "simworld/StreetDrive-v0", **SMALL)
ACTIONS = np.array([[0.0, 0.6], [0.1, 0.6], [-0.1, 0.5], [0.0, 0.4]], np.float32)


def rollout(env, seed, options=None):
    """Observations of a reset and the fixed actions, as one byte string per step."""
    obs, _ = env.reset(seed=seed, options=options)
    out = [b"".join(np.ascontiguousarray(v).tobytes() for _, v in sorted(obs.items()))]
    for a in ACTIONS:
        obs = env.step(a)[0]
        out.append(b"".join(np.ascontiguousarray(v).tobytes() for _, v in sorted(obs.items())))
    return out


def test_street_drive_env():
    env = gym.make("simworld/StreetDrive-v0", world="tiny", resolution=(96, 72), depth=True)
    check_env(env.unwrapped)  # makes and closes two more environments beside this one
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
    assert info["K"].shape == (3, 3) and np.allclose(
        info["pose"][:3, :3] @ info["pose"][:3, :3].T, np.eye(3)
    )
    obs, info = env.reset(seed=3, options={"condition": "summer-sun", "start": 10.0})
    assert obs["left"].mean() > dark + 20  # daylight is brighter than night at the same place
    env.close()
    env.close()  # a second close has no effect


def test_many_environments_in_any_order():
    gc.collect()  # renderers of earlier tests left to the collector go now, not during the counts
    before = gl.gl_contexts()
    a, b, c = make(), make(), make()
    a.reset(seed=0)
    b.reset(seed=1)
    b.close()  # closing one leaves the others working
    a.step(ACTIONS[0])
    c.reset(seed=2)
    a.close()
    c.step(ACTIONS[0])
    b.close()
    assert gl.gl_contexts() == before + 1  # c's alone
    c.close()
    c.close()
    assert gl.gl_contexts() == before  # the last one closed released its context
    with pytest.raises(gym.error.ResetNeeded):
        c.unwrapped.step(ACTIONS[0])
    d = make(render_mode="rgb_array")  # a fresh one after everything was closed
    d.reset(seed=0)
    assert d.render().shape == (48, 64, 3)
    d.close()


def test_same_bytes_alone_in_a_vector_and_after_another_closed():
    env = make(depth=True, voxels="bo")
    alone = rollout(env, 5)
    assert rollout(env, 5) == alone  # the same environment again
    env.close()
    other = make(depth=True, voxels="bo")  # created after another one was closed
    other.reset(seed=9)
    again = make(depth=True, voxels="bo")
    other.close()
    assert rollout(again, 5) == alone
    again.close()
    vec = SyncVectorEnv([functools.partial(make, depth=True, voxels="bo")] * 2)
    obs, _ = vec.reset(seed=5)  # env i gets seed 5 + i
    first = [b"".join(np.ascontiguousarray(v[0]).tobytes() for _, v in sorted(obs.items()))]
    for a in ACTIONS:
        obs = vec.step(np.stack([a, a]))[0]
        first.append(b"".join(np.ascontiguousarray(v[0]).tobytes() for _, v in sorted(obs.items())))
    assert first == alone
    assert obs["left"][1].tobytes() != obs["left"][0].tobytes()  # another seed: another drive
    vec.close()
    vec.close()


def test_async_vector_env_in_worker_processes():
    fn = functools.partial(StreetDriveEnv, **SMALL)  # picklable for spawned workers
    ref = make()
    first, _ = ref.reset(seed=11)
    ref_step = ref.step(ACTIONS[0])[0]["left"]
    # spawn: this process holds a live renderer (ref), which a forked worker could not use
    vec = AsyncVectorEnv([fn, fn], context="spawn")
    obs, info = vec.reset(seed=11)
    assert obs["left"].shape == (2, 48, 64, 3) and list(info["condition"]) == ["summer-sun"] * 2
    assert obs["left"][0].tobytes() == first["left"].tobytes()  # the same bytes in another process
    obs, reward, terminated, truncated, info = vec.step(np.stack([ACTIONS[0]] * 2))
    assert obs["left"][0].tobytes() == ref_step.tobytes() and reward.shape == (2,)
    vec.close()
    vec.close()
    ref.close()


def _render_in_fork(queue):
    env = make()
    try:
        env.reset(seed=0)
        queue.put("rendered")
    except StructVPRError as e:
        queue.put(str(e))


def test_a_fork_with_live_renderers_is_refused_not_hung():
    env = make()
    env.reset(seed=0)
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    p = ctx.Process(target=_render_in_fork, args=(queue,))
    p.start()
    message = queue.get(timeout=60)
    p.join(timeout=30)
    assert "forked" in message and "spawn" in message
    env.step(ACTIONS[0])  # the parent's renderer is untouched
    env.close()


def test_gt_voxel_grid_of_the_structure_around_the_car():
    env = make(voxels={"kind": "bo", "box": (40, 40, 20), "shape": (40, 40, 20), "keyframes": 3})
    assert env.observation_space["voxels"].shape == (40, 40, 20)
    obs, _ = env.reset(seed=1, options={"start": 30.0})
    first = obs["voxels"].sum()
    for a in ACTIONS[:3]:
        obs = env.step(a)[0]
    grid = obs["voxels"]
    assert env.observation_space.contains(obs) and set(np.unique(grid)) <= {0.0, 1.0}
    assert grid.sum() > first  # points of three steps, not one
    # the road 1.5 m below the camera: voxel layer k = (1.5 + 10) / 20 * 20 = 11 holds most points,
    # and the road ahead (i > 20) rather than behind the camera, which it cannot see
    layers = grid.sum(axis=(0, 1))
    assert int(np.argmax(layers)) == 11
    assert grid[21:, :, 11].sum() > 10 * grid[:19, :, 11].sum()
    env.close()


def test_bad_arguments_are_named():
    with pytest.raises(ConfigError, match="no condition preset 'nite'"):
        make(condition="nite")
    with pytest.raises(ConfigError, match="nowhere"):
        make(world="nowhere")
    with pytest.raises(ConfigError, match="voxels.*'cube'"):
        make(voxels="cube")
    with pytest.raises(ConfigError, match="resolution"):
        make(resolution=(8, 8))
    env = make()
    with pytest.raises(ConfigError, match="unknown reset option.*conditon"):
        env.reset(seed=0, options={"conditon": "night"})
    env.close()
