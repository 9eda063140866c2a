"""The light of a condition (`Look`), and how the renderer marks surfaces for the effects.

`Look` holds the sun, sky, ambient light and lamps: baked per vertex by day, deferred to the
effects (`simworld.post`) at dusk and night. The alpha tags mark surfaces for the effects; the
sun's shadow camera is placed by the renderer and read by the effects.
"""

import math

import numpy as np

# The alpha channel tags surfaces for the effects: 1 plain, TAG_WET road (rain sheen),
# TAG_LAMP emissive, 0 sky.
TAG_WET, TAG_LAMP = 0.8, 0.4
# The sun's camera sits this far away along the sun (nearly parallel rays); its shadow map
# covers 90 m across, ahead of the car.
SUN_DISTANCE, SHADOW_HALF_WIDTH = 2000.0, 45.0


class Look:
    """Sun, sky and ambient light of a condition; baked per vertex (day) or deferred (night)."""

    def __init__(self, c):
        az, el = c.sun()
        self.sun_dir = np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)]
        )  # towards the sun
        day = float(
            np.clip((el + math.radians(6)) / math.radians(16), 0.0, 1.0)
        )  # 0 at night, 1 by 10 deg up
        warm = float(np.clip(1.0 - el / math.radians(25), 0.0, 1.0))
        overcast = c.sky == "overcast"
        self.sun = 0.0 if (overcast or el <= 0) else 0.62 * day
        self.sun_colour = np.array([1.0, 1.0 - 0.22 * warm, 1.0 - 0.5 * warm])
        self.sky_light = (0.5 if overcast else 0.18) * day
        self.ambient = (0.42 if overcast else 0.3) * day
        self.deferred = day < 0.35  # dusk and night: lamps and headlights light the scene
        self.night_ambient = 0.04 + 0.3 * day
        self.lamps = c.lamps_on()
        self.headlights = c.headlights_on()
        self.lamp_light = (
            np.array([1.0, 0.95, 0.85]) if self.lamps else np.array([0.35, 0.35, 0.35])
        )
        if day < 0.05:
            self.sky = ((0.05, 0.05, 0.08), (0.01, 0.01, 0.03))
        elif overcast:
            self.sky = ((0.8, 0.81, 0.82), (0.64, 0.66, 0.69))
        else:
            self.sky = (
                (0.75 + 0.2 * warm, 0.82 - 0.1 * warm, 0.92 - 0.35 * warm),
                (0.35, 0.55, 0.9),
            )
        self.sky = tuple(tuple(v * max(day, 0.08) ** 0.5 for v in col) for col in self.sky)

    def vertex_light(self, normals):
        """Light reaching each vertex (RGB factor on the albedo: ambient, sky from above, sun)
        and the sun's share of it (what a shadow takes away)."""
        if self.deferred:
            return np.ones((len(normals), 3), np.float32), np.zeros(len(normals), np.float32)
        up = -normals[:, 2:3]
        sun = self.sun * np.clip(normals @ self.sun_dir, 0.0, None)[:, None]
        L = self.ambient + self.sky_light * (0.6 + 0.4 * up)
        share = (sun / (L + sun + 1e-6))[:, 0]
        return np.clip(L + sun * self.sun_colour, 0.0, 1.0).astype(np.float32), share.astype(
            np.float32
        )
