"""Procedural 3D textures of the synthetic scenes, and the random styles objects and rooms use.

Textures are functions of the primitive-local 3D point (so they are multi-view consistent):
cells (tiles, bricks, planks, printed blocks) with a palette, grout lines, fine speckle and a
few sinusoids. The hash tables are fixed (seeded once), so a texture's look depends only on
its parameters and salt.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# A fixed table of uniform random values, indexed by an integer hash of a lattice cell.
_TABLE_BITS = 16
_TABLE = np.random.default_rng(20240601).random(1 << _TABLE_BITS).astype(np.float32)
_TABLE2 = np.random.default_rng(20240602).random(1 << _TABLE_BITS).astype(np.float32)
_MASK = (1 << _TABLE_BITS) - 1


def _cell_hash(ix: np.ndarray | None, iy: np.ndarray | None, iz: np.ndarray | None,
               salt: int) -> np.ndarray:
    """Table index (uint32 array) per integer lattice cell (uint32 arrays, ``None`` = 0)."""
    h = None
    for arr, mult in ((ix, 73856093), (iy, 19349663), (iz, 83492791)):
        if arr is None:
            continue
        term = arr * np.uint32(mult)
        h = term if h is None else h ^ term
    h = h ^ np.uint32((salt * 2654435761) & 0xFFFFFFFF)
    h ^= h >> np.uint32(13)
    h *= np.uint32(0x5BD1E995)
    h ^= h >> np.uint32(15)
    return h & np.uint32(_MASK)


def _cell_random(ix, iy, iz, salt: int) -> np.ndarray:
    """Uniform [0, 1) float32 per integer lattice cell (see :func:`_cell_hash`)."""
    return np.take(_TABLE, _cell_hash(ix, iy, iz, salt))


def _ifloor(x: np.ndarray) -> np.ndarray:
    """floor(x) as uint32 (two's complement wrap for negatives; a hash input)."""
    return np.floor(x).astype(np.int32).view(np.uint32)


@dataclass
class Texture:
    """A procedural 3D texture: albedo in [0, 1] from local points, metres.

    Attributes:
        palette: (K, 3) RGB colours in [0, 1]; each cell takes one.
        cell: (3,) cell sizes along local x, y, z, metres (``inf`` = one cell along that axis).
        row_shift: brick offset: the cells along the other horizontal axis shift by
            ``row_shift`` cells per row of the axis ``row_axis`` (0.5 for bricks, 0 for tiles).
        row_axis: the axis whose cell index shifts the rows.
        grout_axes: (3,) bools, axes whose cell boundaries draw dark lines.
        grout_width: line half-width, metres; ``grout_dark``: darkening factor of the lines.
        jitter: per-cell brightness variation (fraction).
        speckle_size: fine speckle cell size, metres; ``speckle``: its brightness amplitude.
        waves: (M, 4) rows (dx, dy, dz, amplitude): adds amplitude * sin(2 pi p.d + phase) to
            the brightness; |d| is the spatial frequency, cycles per metre.
        phases: (M,) radians.
        salt: hash salt, so two textures with the same parameters still differ.
    """

    palette: np.ndarray
    cell: np.ndarray
    row_shift: float = 0.0
    row_axis: int = 1
    grout_axes: tuple[bool, bool, bool] = (False, False, False)
    grout_width: float = 0.0
    grout_dark: float = 0.0
    jitter: float = 0.1
    speckle_size: float = 0.01
    speckle: float = 0.1
    waves: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    phases: np.ndarray = field(default_factory=lambda: np.zeros(0))
    salt: int = 0

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """Albedo (N, 3) float32 in [0, 1] at local points ``p`` (N, 3), metres."""
        p = np.asarray(p, dtype=np.float32)
        r, g, b = self.planes(p[:, 0].copy(), p[:, 1].copy(), p[:, 2].copy())
        return np.clip(np.stack([r, g, b], axis=1), 0.0, 1.0)

    def planes(self, x: np.ndarray | None, y: np.ndarray | None, z: np.ndarray | None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Albedo as three (N,) float32 planes (R, G, B) at local points given as (N,) planes.

        A ``None`` plane means that coordinate is 0 everywhere (a floor or a wall). Values may
        slightly exceed [0, 1] (the renderer clips the final image).
        """
        pc = (x, y, z)
        n = len(next(c for c in pc if c is not None))
        cell = np.asarray(self.cell, dtype=np.float64)
        q: list[np.ndarray | None] = [None, None, None]
        for a in range(3):
            if np.isfinite(cell[a]) and pc[a] is not None:
                q[a] = pc[a] * np.float32(1.0 / cell[a])
        if self.row_shift and q[self.row_axis] is not None:
            ax = 0 if self.row_axis != 0 else 2
            if q[ax] is not None:
                q[ax] = q[ax] + np.float32(self.row_shift) * np.floor(q[self.row_axis])
        idx = [None if qa is None else _ifloor(qa) for qa in q]
        if all(i is None for i in idx):
            r = np.zeros(n, np.float32)
            r2 = np.full(n, 0.5, np.float32)
        else:
            hsh = _cell_hash(*idx, self.salt)
            r = np.take(_TABLE, hsh)
            r2 = np.take(_TABLE2, hsh)
        k = len(self.palette)
        pal = np.asarray(self.palette, dtype=np.float32)
        which = np.minimum((r * np.float32(k)).astype(np.int32), k - 1)
        bright = np.float32(1.0 - self.jitter) + np.float32(2.0 * self.jitter) * r2
        if self.speckle:
            inv = np.float32(1.0 / self.speckle_size)
            sp = _cell_random(*(None if c is None else _ifloor(c * inv) for c in pc), self.salt + 13)
            bright += np.float32(2.0 * self.speckle) * sp - np.float32(self.speckle)
        for (dx, dy, dz, amp), ph in zip(self.waves, self.phases):
            arg = None
            for c, dc in zip(pc, (dx, dy, dz)):
                if c is not None and dc:
                    term = c * np.float32(2 * np.pi * dc)
                    arg = term if arg is None else arg + term
            if arg is not None:
                bright += np.float32(amp) * np.sin(arg + np.float32(ph))
        if self.grout_width > 0 and any(self.grout_axes):
            line = None
            for a in range(3):
                if self.grout_axes[a] and q[a] is not None:
                    f = (q[a] - np.floor(q[a])) * np.float32(cell[a])
                    m = (f < self.grout_width) | (f > cell[a] - self.grout_width)
                    line = m if line is None else (line | m)
            if line is not None:
                bright[line] *= np.float32(1.0 - self.grout_dark)
        out = []
        for c in range(3):
            out.append(np.take(pal[:, c], which) * bright if k > 1 else bright * pal[0, c])
        return out[0], out[1], out[2]


def random_colour(rng: np.random.Generator, sat: tuple[float, float] = (0.3, 0.9),
                  val: tuple[float, float] = (0.35, 0.95), hue: float | None = None) -> np.ndarray:
    """One RGB colour (3,) in [0, 1] from a random (or given, [0, 1)) hue and saturation/value ranges."""
    h = rng.random() if hue is None else hue
    s = rng.uniform(*sat)
    v = rng.uniform(*val)
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i])


def random_palette(rng: np.random.Generator, n: int, **kw) -> np.ndarray:
    """(n, 3) random colours around one random base hue (plus an accent)."""
    base = rng.random()
    cols = [random_colour(rng, hue=(base + rng.normal(0, 0.06)) % 1.0, **kw) for _ in range(n - 1)]
    cols.append(random_colour(rng, hue=(base + 0.5) % 1.0, **kw))
    return np.stack(cols)


def random_waves(rng: np.random.Generator, m: int, freq: tuple[float, float],
                 amp: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(m, 4) random sinusoid rows (direction * frequency [cycles/m], amplitude) and (m,) phases."""
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d *= rng.uniform(*freq, size=(m, 1))
    a = rng.uniform(*amp, size=(m, 1))
    return np.concatenate([d, a], axis=1), rng.uniform(0, 2 * np.pi, size=m)


def object_texture(rng: np.random.Generator, kind: str, palette: np.ndarray | None = None) -> Texture:
    """A random object texture of a style: ``print``, ``solid``, ``stripes``, ``wood``, ``dark``."""
    salt = int(rng.integers(1, 1 << 30))
    if kind == "print":
        pal = random_palette(rng, int(rng.integers(3, 6))) if palette is None else palette
        waves, ph = random_waves(rng, 2, (8, 30), (0.04, 0.1))
        c = rng.uniform(0.015, 0.05)
        return Texture(pal, np.array([c, c * rng.uniform(0.5, 2), c]), jitter=0.15,
                       speckle_size=0.004, speckle=0.06, waves=waves, phases=ph, salt=salt)
    if kind == "stripes":
        pal = random_palette(rng, 3) if palette is None else palette
        waves, ph = random_waves(rng, 1, (10, 30), (0.03, 0.08))
        return Texture(pal, np.array([np.inf, rng.uniform(0.008, 0.03), np.inf]), jitter=0.1,
                       speckle_size=0.003, speckle=0.08, waves=waves, phases=ph, salt=salt)
    if kind == "wood":
        base = random_colour(rng, sat=(0.4, 0.7), val=(0.35, 0.7), hue=rng.uniform(0.05, 0.11))
        pal = np.stack([base, base * 0.85, base * 1.1])
        waves = np.array([[rng.uniform(30, 60), 0, 0, 0.12], [0, 0, rng.uniform(5, 15), 0.06]])
        return Texture(pal, np.array([np.inf, np.inf, rng.uniform(0.04, 0.1)]), jitter=0.08,
                       speckle_size=0.003, speckle=0.07, waves=waves,
                       phases=rng.uniform(0, 6.28, 2), salt=salt)
    if kind == "dark":
        v = rng.uniform(0.08, 0.25)
        pal = np.array([[v, v, v * 1.05], [v * 1.2, v * 1.2, v * 1.2]])
        waves, ph = random_waves(rng, 2, (10, 40), (0.05, 0.12))
        return Texture(pal, np.full(3, rng.uniform(0.01, 0.03)), jitter=0.2,
                       speckle_size=0.003, speckle=0.15, waves=waves, phases=ph, salt=salt)
    # solid
    pal = (np.stack([random_colour(rng)] * 2) * np.array([[1.0], [0.92]])
           if palette is None else palette)
    waves, ph = random_waves(rng, 2, (5, 25), (0.03, 0.08))
    return Texture(pal, np.full(3, rng.uniform(0.02, 0.06)), jitter=0.06, speckle_size=0.004,
                   speckle=0.08, waves=waves, phases=ph, salt=salt)


def room_textures(rng: np.random.Generator) -> tuple[Texture, Texture, Texture]:
    """Random (floor, walls, ceiling) textures with plenty of detail."""
    salt = lambda: int(rng.integers(1, 1 << 30))  # noqa: E731
    style = rng.choice(["tiles", "planks", "carpet"])
    if style == "tiles":
        t = rng.uniform(0.25, 0.6)
        floor = Texture(random_palette(rng, 3, sat=(0.05, 0.4), val=(0.45, 0.9)),
                        np.array([t, np.inf, t]), grout_axes=(True, False, True),
                        grout_width=0.006, grout_dark=0.55, jitter=0.12, speckle_size=0.02,
                        speckle=0.12, waves=random_waves(rng, 3, (2, 9), (0.04, 0.1))[0],
                        phases=rng.uniform(0, 6.28, 3), salt=salt())
    elif style == "planks":
        base = random_colour(rng, sat=(0.35, 0.7), val=(0.4, 0.75), hue=rng.uniform(0.05, 0.11))
        pw = rng.uniform(0.1, 0.2)
        floor = Texture(np.stack([base, base * 0.82, base * 1.12, base * 0.93]),
                        np.array([rng.uniform(0.8, 1.6), np.inf, pw]), row_shift=0.37, row_axis=2,
                        grout_axes=(True, False, True), grout_width=0.003, grout_dark=0.5,
                        jitter=0.1, speckle_size=0.015, speckle=0.1,
                        waves=np.array([[0, 0, rng.uniform(25, 45), 0.08],
                                        [rng.uniform(1, 3), 0, 0, 0.06]]),
                        phases=rng.uniform(0, 6.28, 2), salt=salt())
    else:
        c = rng.uniform(0.06, 0.15)
        floor = Texture(random_palette(rng, 4, sat=(0.15, 0.45), val=(0.4, 0.7)),
                        np.array([c, np.inf, c]), jitter=0.15, speckle_size=0.012, speckle=0.15,
                        waves=random_waves(rng, 3, (3, 12), (0.05, 0.12))[0],
                        phases=rng.uniform(0, 6.28, 3), salt=salt())
    wall_style = rng.choice(["bricks", "panels"])
    if wall_style == "bricks":
        bw, bh = rng.uniform(0.2, 0.3), rng.uniform(0.06, 0.1)
        walls = Texture(random_palette(rng, 4, sat=(0.2, 0.6), val=(0.35, 0.8)),
                        np.array([bw, bh, np.inf]), row_shift=0.5, row_axis=1,
                        grout_axes=(True, True, False), grout_width=0.008, grout_dark=0.45,
                        jitter=0.15, speckle_size=0.02, speckle=0.12, salt=salt())
    else:
        walls = Texture(random_palette(rng, 5, sat=(0.1, 0.6), val=(0.4, 0.9)),
                        np.array([rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.7), np.inf]),
                        grout_axes=(True, True, False), grout_width=0.01, grout_dark=0.35,
                        jitter=0.15, speckle_size=0.025, speckle=0.1,
                        waves=random_waves(rng, 3, (2, 8), (0.05, 0.1))[0],
                        phases=rng.uniform(0, 6.28, 3), salt=salt())
    ceiling = Texture(np.array([[0.85, 0.85, 0.82], [0.8, 0.8, 0.78]]), np.array([0.6, np.inf, 0.6]),
                      grout_axes=(True, False, True), grout_width=0.01, grout_dark=0.3,
                      jitter=0.05, speckle_size=0.03, speckle=0.06, salt=salt())
    return floor, walls, ceiling
