"""Smooth random signals of the synthetic captures (camera paths, hand shake)."""

from __future__ import annotations

import numpy as np


def smooth_noise(rng: np.random.Generator, n: int, terms: int = 3,
                 max_cycles: float = 2.0) -> np.ndarray:
    """(n,) smooth random signal in about [-1, 1] (a few low-frequency sinusoids)."""
    t = np.linspace(0.0, 1.0, n)
    out = np.zeros(n)
    amps = rng.uniform(0.3, 1.0, terms)
    for a, f, ph in zip(amps, rng.uniform(0.2, max_cycles, terms), rng.uniform(0, 2 * np.pi, terms)):
        out += a * np.sin(2 * np.pi * f * t + ph)
    return out / amps.sum()
