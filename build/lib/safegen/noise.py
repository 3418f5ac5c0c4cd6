"""Seeded standard-normal draws, bit-identical in Python and in the C harness.

Both simulators draw sensor noise (``Sensor.noise``) from this generator, so a noisy run is
reproducible and the C-vs-Python closed-loop check stays exact.  The generator is SplitMix64
(Steele, Lea, Flood 2014) for uniforms and the Box-Muller transform (cosine branch) for normals::

    z  = s += 0x9E3779B97F4A7C15;  z = (z ^ z >> 30) * 0xBF58476D1CE4E5B9;
    z  = (z ^ z >> 27) * 0x94D049BB133111EB;  z ^= z >> 31
    u1 = ((z1 >> 11) + 1) 2^-53  in (0, 1],   u2 = (z2 >> 11) 2^-53  in [0, 1)
    n  = sqrt(-2 log u1) cos(2 pi u2)

``math.log``/``math.cos``/``math.sqrt`` call the same C library as the harness (numpy's vectorised
versions may differ in the last bit), which makes the draws identical to the C ones.
The C twin is ``sg_noise_normal`` in ``harness/sg_harness.c``.
"""
from __future__ import annotations

import math

_MASK = (1 << 64) - 1
_TWO_PI = 6.283185307179586


class NormalNoise:
    """``next()`` gives one standard normal draw; ``draw(n)`` a list of n."""

    def __init__(self, seed: int):
        self.state = int(seed) & _MASK

    def _next64(self) -> int:
        self.state = (self.state + 0x9E3779B97F4A7C15) & _MASK
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
        return z ^ (z >> 31)

    def next(self) -> float:
        u1 = ((self._next64() >> 11) + 1) * 2.0 ** -53
        u2 = (self._next64() >> 11) * 2.0 ** -53
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(_TWO_PI * u2)

    def draw(self, n: int) -> list[float]:
        return [self.next() for _ in range(n)]
