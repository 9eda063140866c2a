"""simworld: procedural street worlds driven and rendered in stereo under many conditions.

Importing the package is light: the renderer (pyrender/EGL) and pybullet load only when a
traversal is generated or the gymnasium environment is made.
"""

__version__ = "0.1.0"

import gymnasium as _gym

# Registering costs no simulator import: the entry point is a string, loaded by gymnasium.make.
if "simworld/StreetDrive-v0" not in _gym.registry:
    _gym.register(
        id="simworld/StreetDrive-v0",
        entry_point="simworld.env:StreetDriveEnv",
        max_episode_steps=2000,
    )
