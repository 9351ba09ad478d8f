"""Lighting of the hard suite: two or three coloured lights per clip and an exposure that drifts.

The easy suite keeps its one fixed white light (:mod:`~.render`'s ``LIGHT_DIR``, ``AMBIENT``,
``DIFFUSE``); a hard scene carries a :class:`Lighting` instead:

- an ambient term, a slightly tinted grey;
- 2 or 3 lights, each directional (sun- or window-like: a direction towards the light) or a
  point (a lamp under the ceiling, its intensity falling with the squared distance, normalised
  at the objects' centre so that the drawn intensity is what the objects receive), each with a
  colour between warm and cool white (a colour temperature plus a small tint, its largest
  channel 1) and an intensity;
- Lambertian shading (view independent: a NeRF's view dependence is not what the suite tests),
  no cast shadows beyond the renderer's soft contact shadows;
- an exposure gain per frame: a smooth drift along the clip, as a phone's auto-exposure,
  multiplying the linear image before it is quantised.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Warm (about 2700 K) and cool (about 6500 K) white, RGB with the largest channel 1.
WARM = np.array([1.0, 0.78, 0.55])
COOL = np.array([0.82, 0.9, 1.0])


@dataclass
class Light:
    """One light.

    Attributes:
        kind: ``"directional"`` or ``"point"``.
        vector: (3,) scene frame: the unit direction *towards* the light (directional), or the
            light's position in metres (point).
        colour: (3,) RGB in [0, 1], largest channel 1.
        intensity: the irradiance factor it gives a surface facing it (at ``ref_distance`` for
            a point light).
        ref_distance: metres; a point light's intensity at distance d is
            ``intensity * (ref_distance / d) ** 2`` (capped at 3x); unused for directional.
    """

    kind: str
    vector: np.ndarray
    colour: np.ndarray
    intensity: float
    ref_distance: float = 1.0

    def to_json(self, to_world: np.ndarray | None = None) -> dict:
        """The light as JSON; ``to_world`` (4, 4) maps its direction or position from the
        scene frame into another (the clip's world)."""
        key = "direction" if self.kind == "directional" else "position"
        v = np.asarray(self.vector, float)
        if to_world is not None:
            v = to_world[:3, :3] @ v + (to_world[:3, 3] if self.kind == "point" else 0.0)
        out = {"kind": self.kind, key: [round(float(x), 6) for x in v],
               "colour": [round(float(v), 6) for v in self.colour],
               "intensity": round(float(self.intensity), 6)}
        if self.kind == "point":
            out["ref_distance"] = round(float(self.ref_distance), 6)
        return out


@dataclass
class Lighting:
    """Ambient plus lights, and the per-frame exposure gains.

    Attributes:
        ambient: (3,) RGB ambient irradiance.
        lights: the :class:`Light` list (two or more).
        gains: (N,) exposure gain per frame (multiplies the linear image), or empty.
    """

    ambient: np.ndarray
    lights: list[Light]
    gains: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def irradiance(self, px: np.ndarray, py: np.ndarray, pz: np.ndarray,
                   nx, ny, nz) -> list[np.ndarray]:
        """Three (M,) float32 planes (R, G, B) of irradiance at scene points with unit normals.

        ``px, py, pz`` (M,) float32 metres; ``nx, ny, nz`` (M,) float32 arrays or scalars
        (a floor or a wall has one normal).
        """
        m = len(px)
        out = [np.full(m, np.float32(a), np.float32) for a in self.ambient]
        for light in self.lights:
            v = light.vector.astype(np.float32)
            if light.kind == "directional":
                lam = np.maximum(nx * v[0] + ny * v[1] + nz * v[2], np.float32(0.0))
                lam = np.broadcast_to(np.asarray(lam, np.float32), (m,))
            else:
                dx, dy, dz = v[0] - px, v[1] - py, v[2] - pz
                d2 = np.maximum(dx * dx + dy * dy + dz * dz, np.float32(1e-4))
                inv = np.float32(1.0) / np.sqrt(d2)
                cos = np.maximum((nx * dx + ny * dy + nz * dz) * inv, np.float32(0.0))
                fall = np.minimum(np.float32(light.ref_distance ** 2) / d2, np.float32(3.0))
                lam = cos * fall
            for c in range(3):
                out[c] = out[c] + np.float32(light.intensity * light.colour[c]) * lam
        return out

    def to_json(self, to_world: np.ndarray | None = None) -> dict:
        """Ambient, lights (:meth:`Light.to_json`, mapped by ``to_world`` (4, 4) when given)
        and the exposure gains, as JSON."""
        g = np.asarray(self.gains, float)
        return {"ambient": [round(float(v), 6) for v in self.ambient],
                "lights": [light.to_json(to_world) for light in self.lights],
                "exposure_gains": [round(float(v), 6) for v in g],
                "exposure_range": [round(float(g.min()), 6), round(float(g.max()), 6)]
                if len(g) else None}


def _white(rng: np.random.Generator) -> np.ndarray:
    """(3,) a random white between warm and cool, slightly tinted, largest channel 1."""
    c = WARM + (COOL - WARM) * rng.uniform(0.0, 1.0)
    c = c * (1.0 + rng.normal(0.0, 0.04, 3))
    return np.clip(c / c.max(), 0.0, 1.0)


def random_lighting(rng: np.random.Generator, centre: np.ndarray, num_frames: int,
                    room_lo: np.ndarray, room_hi: np.ndarray) -> Lighting:
    """Random lights for a scene whose objects are around ``centre`` (3,) (scene frame, m).

    Point lamps hang 0.25-0.5 m under the ceiling, 0.5-2 m from the centre horizontally, kept
    0.15 m inside the room (``room_lo``, ``room_hi``: (3,) its corners, m).
    Intensities: ambient 0.2-0.45, each light 0.2-0.55 (the lights together about what the
    easy suite's 0.5 ambient + 0.5 diffuse give); the exposure gain drifts smoothly
    (:func:`exposure_gains`).
    """
    ambient = rng.uniform(0.2, 0.45) * _white(rng) ** 0.3
    lights = []
    for _ in range(int(rng.integers(2, 4))):
        colour = _white(rng)
        intensity = rng.uniform(0.2, 0.55)
        if rng.random() < 0.5:
            az = rng.uniform(-np.pi, np.pi)
            el = np.deg2rad(rng.uniform(20.0, 75.0))
            v = np.array([np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)])
            lights.append(Light("directional", v, colour, intensity))
        else:
            az, r = rng.uniform(-np.pi, np.pi), rng.uniform(0.5, 2.0)
            pos = np.array([centre[0] + r * np.cos(az), room_hi[1] - rng.uniform(0.25, 0.5),
                            centre[2] + r * np.sin(az)])
            pos[[0, 2]] = np.clip(pos[[0, 2]], room_lo[[0, 2]] + 0.15, room_hi[[0, 2]] - 0.15)
            lights.append(Light("point", pos, colour, intensity,
                                ref_distance=float(np.linalg.norm(pos - centre))))
    return Lighting(ambient, lights, exposure_gains(rng, num_frames))


def exposure_gains(rng: np.random.Generator, n: int, fps: float = 30.0) -> np.ndarray:
    """(n,) exposure gains of frames at ``fps``: exp of a smooth drift about 1.

    The drift is two sinusoids of 0.2-1 Hz (a phone's auto-exposure settling over seconds, so
    the frame-to-frame change depends on time, not on the clip's length), 0.05-0.25 in log
    units, plus an offset of up to +-0.1.
    """
    t = np.arange(n) / fps
    amp = rng.uniform(0.05, 0.25)
    w = rng.uniform(0.3, 1.0, 2)
    f = rng.uniform(0.2, 1.0, 2)
    ph = rng.uniform(0, 2 * np.pi, 2)
    drift = (w[:, None] * np.sin(2 * np.pi * f[:, None] * t + ph[:, None])).sum(0) / w.sum()
    return np.exp(amp * drift + rng.uniform(-0.1, 0.1))
