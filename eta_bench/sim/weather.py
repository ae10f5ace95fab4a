"""Weather and time-of-day presets named after CARLA's, as the camera renders them.

A route's `weather` field is an index into PRESETS (suites may also name the preset). Each preset
holds CARLA's own parameters (sun altitude, cloudiness, precipitation, wetness, fog) and the light
the renderer derives from them: sun and ambient light, the sky's colours, distance fog, rain streaks,
low-sun glare and night lighting. CARLA has no named fog preset; FoggyNoon is CloudyNoon with
CARLA's fog_density = 60, fog_distance = 10 m, as Leaderboard route files set fog by its parameters.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class WeatherPreset:
    """CARLA's WeatherParameters of a preset (same names and units) plus a name."""

    name: str
    sun_altitude: float  # [deg] CARLA's sun_altitude_angle: 90 overhead, < 0 night
    cloudiness: float  # [0, 100]
    precipitation: float  # [0, 100] rain intensity
    wetness: float  # [0, 100] water on the road
    fog_density: float = 0.0  # [0, 100]
    sun_azimuth: float = 0.0  # [deg] CARLA's sun_azimuth_angle; in the world frame, yaw of the sun

    def __post_init__(self) -> None:
        for k in ("cloudiness", "precipitation", "wetness", "fog_density"):
            v = getattr(self, k)
            if not 0.0 <= v <= 100.0:
                raise ValueError(f"WeatherPreset.{k} must be in [0, 100], got {v!r}")
        if not -90.0 <= self.sun_altitude <= 90.0:
            raise ValueError(f"WeatherPreset.sun_altitude must be in [-90, 90], got {self.sun_altitude!r}")

    # Light the renderer derives from the parameters -------------------------------------------

    @property
    def night(self) -> bool:
        return self.sun_altitude < 0.0

    @property
    def wet(self) -> bool:
        return self.wetness >= 30.0 or self.precipitation >= 30.0

    @property
    def sun(self) -> float:
        """Direct sun light on a surface facing it, relative to a clear noon (0 at night, behind
        clouds or in fog)."""
        if self.night:
            return 0.0
        alt = min(self.sun_altitude, 60.0) / 60.0
        return (0.35 + 0.65 * alt) * (1.0 - 0.8 * self.cloudiness / 100.0) * (1.0 - 0.5 * self.fog_density / 100.0)

    @property
    def ambient(self) -> float:
        """Sky light on every surface, relative to a clear noon's total."""
        if self.night:
            return 0.10
        alt = min(self.sun_altitude, 60.0) / 60.0
        return 0.45 + 0.15 * alt + 0.1 * self.cloudiness / 100.0 - 0.12 * self.precipitation / 100.0

    @property
    def tint(self) -> tuple[float, float, float]:
        """Colour of the light (R, G, B gains): warm at a low sun, blue at night."""
        if self.night:
            return (0.75, 0.85, 1.25)
        if self.sun_altitude < 20.0 and self.cloudiness < 60.0:
            return (1.2, 0.95, 0.72)
        if self.cloudiness >= 60.0 or self.precipitation > 0.0:
            return (0.95, 0.98, 1.05)
        return (1.0, 1.0, 1.0)

    @property
    def visibility(self) -> float:
        """[m] distance at which fog and haze take 63 % of an object's light."""
        base = 600.0 - 3.0 * self.precipitation - 1.5 * self.cloudiness
        if self.fog_density > 0.0:
            base = min(base, 2400.0 / self.fog_density)
        return max(base, 25.0)

    @property
    def sky(self) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
        """Sky colour at the zenith and at the horizon."""
        if self.night:
            return (8, 10, 22), (28, 32, 50)
        c = self.cloudiness / 100.0
        if self.sun_altitude < 20.0:
            top, hor = (70, 95, 160), (250, 165, 105)
        else:
            top, hor = (75, 125, 205), (175, 200, 230)
        grey = (150, 152, 158) if self.precipitation < 50 else (112, 115, 122)
        mix = lambda a, b, t: tuple(int(round(x + (y - x) * t)) for x, y in zip(a, b))  # noqa: E731
        return mix(top, grey, c * 0.85), mix(hor, grey, c * 0.8)

    @property
    def fog_rgb(self) -> tuple[int, int, int]:
        if self.night:
            return (20, 22, 30)
        return self.sky[1] if self.fog_density < 30.0 else (182, 184, 188)

    @property
    def glare(self) -> float:
        """Strength of veiling glare when the camera looks towards a low sun (0: none)."""
        if self.night or self.sun_altitude > 25.0:
            return 0.0
        return 0.5 * (1.0 - self.cloudiness / 100.0)


# The ordered table a route's `weather` index selects: CARLA's noon and sunset presets, one fog
# preset and CARLA 0.9.14's night presets.
PRESETS: tuple[WeatherPreset, ...] = (
    WeatherPreset("ClearNoon", 75.0, 5.0, 0.0, 0.0, sun_azimuth=-60.0),
    WeatherPreset("CloudyNoon", 75.0, 60.0, 0.0, 0.0, sun_azimuth=-60.0),
    WeatherPreset("WetNoon", 75.0, 5.0, 0.0, 50.0, sun_azimuth=-60.0),
    WeatherPreset("WetCloudyNoon", 75.0, 60.0, 0.0, 50.0, sun_azimuth=-60.0),
    WeatherPreset("SoftRainNoon", 75.0, 20.0, 30.0, 50.0, sun_azimuth=-60.0),
    WeatherPreset("MidRainyNoon", 75.0, 60.0, 60.0, 60.0, sun_azimuth=-60.0),
    WeatherPreset("HardRainNoon", 75.0, 100.0, 100.0, 90.0, sun_azimuth=-60.0),
    WeatherPreset("ClearSunset", 15.0, 5.0, 0.0, 0.0, sun_azimuth=170.0),
    WeatherPreset("CloudySunset", 15.0, 60.0, 0.0, 0.0, sun_azimuth=170.0),
    WeatherPreset("WetSunset", 15.0, 5.0, 0.0, 50.0, sun_azimuth=170.0),
    WeatherPreset("HardRainSunset", 15.0, 100.0, 100.0, 90.0, sun_azimuth=170.0),
    WeatherPreset("FoggyNoon", 75.0, 60.0, 0.0, 10.0, fog_density=60.0, sun_azimuth=-60.0),
    WeatherPreset("ClearNight", -80.0, 5.0, 0.0, 0.0),
    WeatherPreset("WetNight", -80.0, 5.0, 0.0, 50.0),
    WeatherPreset("HardRainNight", -80.0, 100.0, 100.0, 90.0),
)
NAMES: tuple[str, ...] = tuple(p.name for p in PRESETS)
_BY_NAME = {p.name.lower(): i for i, p in enumerate(PRESETS)}


def index_of(weather: int | str) -> int:
    """Index in PRESETS of a preset given by index or (case-insensitive) name; ValueError if none."""
    if isinstance(weather, str):
        i = _BY_NAME.get(weather.strip().lower())
        if i is None:
            raise ValueError(f"unknown weather preset '{weather}' (known: {', '.join(NAMES)})")
        return i
    if isinstance(weather, bool) or not 0 <= int(weather) < len(PRESETS):
        raise ValueError(f"weather index {weather!r} out of range: 0..{len(PRESETS) - 1} ({', '.join(NAMES)})")
    return int(weather)


def preset(weather: int | str) -> WeatherPreset:
    return PRESETS[index_of(weather)]
