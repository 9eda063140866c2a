"""Domain randomisation: condition keys set inline, randomisation specs (scenes/randomize, TOML,
dicts) and their errors, draws in the gymnasium environment (conditions, worlds, seeds) and in
`structvpr generate --randomize N`."""

import datetime as dt
import functools
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import SyncVectorEnv

import simworld  # noqa: F401  (registers simworld/StreetDrive-v0)
from core.errors import ConfigError
from simworld import conditions as C
from simworld import generate as G
from simworld import randomize as Rz
from simworld.plan import plan
from simworld.traversal import open_dataset

make = functools.partial(gym.make, "simworld/StreetDrive-v0", world="tiny", resolution=(64, 48))


def test_condition_keys_set_inline():
    c = C.get("dusk+fog=0.4+structural.roadworks=2+exposure=-0.5+flare=false")
    assert (c.season, c.fog, c.structural.roadworks, c.exposure, c.flare) == (
        "autumn",
        0.4,
        2,
        -0.5,
        False,
    )
    assert c.name == "dusk+fog=0.4+structural.roadworks=2+exposure=-0.5+flare=false"
    assert c.tags == ["dusk", "fog", "roadworks", "autumn"]  # the tags follow the values set
    assert C.get("summer-sun+sky=overcast+rain=0.5").tags == ["overcast", "rain"]  # not "sun"
    assert C.get("low-sun+noise=0.02").tags == [
        "glare",
        "sun",
        "winter",
    ]  # a preset's own tags stay
    with pytest.raises(ConfigError, match="'fgo' is not a condition key.*known: season"):
        C.get("dusk+fgo=1")
    with pytest.raises(ConfigError, match="fog='thick' is not a float"):
        C.get("dusk+fog=thick")
    with pytest.raises(ConfigError, match=r"fog: 2.0 is out of range: a number in \[0, 1\]"):
        C.get("dusk+fog=2")
    with pytest.raises(ConfigError, match="'name' is not a condition key"):
        C.get("dusk+name=x")


def test_specs_load_and_bad_ones_are_named(tmp_path):
    for name in ("default", "wide"):
        assert Rz.load(name).conditions
    f = tmp_path / "mine.toml"
    f.write_text('conditions = ["night"]\nfog = [0.6, 0.2]\n')
    with pytest.raises(
        ConfigError, match=r"mine.toml.fog: \[0.6, 0.2\] is out of range: .* in increasing order"
    ):
        Rz.load(str(f))
    bad = [
        ({"fog": [0.0, 1.5]}, "fog"),
        ({"seasons": ["summr"]}, "seasons: 'summr'"),
        ({"conditions": ["nite"]}, "no condition preset 'nite'"),
        ({"worlds": ["nowhere"]}, "nowhere"),
        ({"time": ["08:00:00", "07:00:00"]}, "later"),
        ({"time": ["8 am", "9 am"]}, "HH:MM:SS"),
        ({"roadworks": [-1, 2]}, "roadworks"),
        ({"fogg": [0, 1]}, "unknown key.*fogg"),
        ("nope", "randomization not found.*default, wide"),
    ]
    for spec, message in bad:
        with pytest.raises(ConfigError, match=message):
            Rz.load(spec)
    with pytest.raises(ConfigError, match="no conditions to draw from"):
        Rz.load({"fog": [0, 1]}).draw_condition(np.random.default_rng(0))


def test_draws_are_reproducible_specs_within_the_ranges():
    spec = Rz.load("wide")
    draws = [spec.draw_condition(np.random.default_rng(3)) for _ in range(2)]
    assert draws[0] == draws[1]  # the same generator state, the same draw
    rng = np.random.default_rng(4)
    seen = set()
    for _ in range(20):
        c = C.get(spec.draw_condition(rng))  # the string alone reproduces the condition
        seen.add(c.season)
        month = c.when().month
        assert (
            month
            in {
                "spring": (3, 4, 5),
                "summer": (6, 7, 8),
                "autumn": (9, 10, 11),
                "winter": (12, 1, 2),
            }[c.season]
        )  # the date carries the season
        assert dt.time(5, 30) <= c.when().time() <= dt.time(22, 30)
        assert 0 <= c.fog <= 0.5 and -1 <= c.exposure <= 1 and 0 <= c.structural.roadworks <= 2
    assert len(seen) >= 3


def test_environment_draws_conditions_and_worlds_per_episode():
    env = make(condition=["night", "summer-sun", "winter-snow"])
    drawn = [env.reset(seed=s)[1]["condition"] for s in range(16)]
    assert set(drawn) == {"night", "summer-sun", "winter-snow"}
    assert env.reset(seed=3)[1]["condition"] == drawn[3]
    info = env.reset(seed=0, options={"condition": "fog+exposure=0.5"})[
        1
    ]  # an episode's own condition
    assert info["condition"] == "fog+exposure=0.5"
    info = env.reset(seed=0, options={"randomize": {"conditions": ["dusk"], "fog": [0.2, 0.3]}})[1]
    assert info["condition"].startswith("dusk+fog=0.2")
    env.close()
    env = make(
        randomize={
            "worlds": ["tiny"],
            "world_seeds": [100, 101],
            "conditions": ["rain"],
            "noise": [0.0, 0.05],
        }
    )
    seeds = set()
    for s in range(4):
        obs, info = env.reset(seed=s)
        assert info["world"] == "tiny" and C.get(info["condition"]).rain == 0.8
        seeds.add(info["world_seed"])
    assert seeds == {100, 101}  # another seed of the recipe: another permanent world
    env.close()


def test_vector_of_two_differently_randomised_environments():
    vec = SyncVectorEnv(
        [functools.partial(make, randomize="default"), functools.partial(make, randomize="wide")]
    )
    obs, info = vec.reset(seed=0)
    assert info["condition"][1].startswith(
        "summer-sun+season="
    )  # wide: seasons drawn on a plain preset
    assert info["condition"][0].split("+")[0] in Rz.load("default").conditions
    again = SyncVectorEnv(
        [functools.partial(make, randomize="default"), functools.partial(make, randomize="wide")]
    )
    obs2, info2 = again.reset(seed=0)
    assert (
        list(info2["condition"]) == list(info["condition"])
        and obs2["left"].tobytes() == obs["left"].tobytes()
    )
    vec.close()
    again.close()


def test_generate_randomize_draws_conditions(tmp_path):
    small = dict(
        world="tiny",
        frames=2,
        distance=4.0,
        resolution=(64, 48),
        quiet=True,
        contact_sheet=False,
        depth=False,
    )
    cfg = G.GenerateConfig(
        conditions=["night"], randomize=2, randomization="wide", out=str(tmp_path / "a"), **small
    )
    jobs = plan(cfg)
    assert [j.condition for j in jobs][0] == "night" and len(jobs) == 3
    assert [j.condition for j in plan(cfg)] == [j.condition for j in jobs]  # same seed, same draws
    assert [j.condition for j in plan(G.GenerateConfig(**dict(vars(cfg), seed=1)))] != [
        j.condition for j in jobs
    ]
    G.main(cfg)
    names = {t.sim_meta["condition"]["name"] for t in open_dataset(tmp_path / "a")}
    assert names == {j.condition for j in jobs}
    assert G.main(cfg)["traversals"][2]["resumed_at"] == -1  # a second run finds them complete
    with pytest.raises(ConfigError, match="one world"):
        plan(
            G.GenerateConfig(
                conditions=[], randomize=1, randomization=str(_spec(tmp_path, 'worlds = ["tiny"]'))
            )
        )
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "structvpr",
            "generate",
            "--world",
            "tiny",
            "--randomize",
            "1",
            "--randomization",
            str(_spec(tmp_path, "fog = [0.5, 0.1]\n")),
            "--out",
            str(tmp_path / "b"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "spec.toml.fog" in r.stderr


def _spec(tmp_path, text):
    path = tmp_path / "spec.toml"
    path.write_text('conditions = ["night"]\n' + text + "\n")
    return path
