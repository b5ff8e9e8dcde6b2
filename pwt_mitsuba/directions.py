"""Direction sets of BTF measurements and the paraboloid map.

Conventions (shared by every format, the encoder and the plugins):

* theta is the polar angle from the surface normal +z, phi = atan2(y, x) from the
  texture's +x (u) axis, both in **degrees** in this API;
* unit vector = (sin t cos p, sin t sin p, cos t);
* paraboloid map (Heidrich & Seidel 1998): (u, v) = (x, y) / (1 + z), so
  r = tan(theta / 2) and the horizon is the unit circle.

Example
-------
>>> d = Directions.ubo81()
>>> len(d), d.theta[1], d.phi[2]
(81, 15.0, 60.0)
>>> round(float(d.paraboloid()[1][0]), 6) == round(math.tan(math.radians(7.5)), 6)
True
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from . import compute as C
from .errors import BTFError

__all__ = ["Directions", "paraboloid", "from_paraboloid", "UBO81_RINGS", "UBO151_RINGS"]

# (theta deg, count, phi offset deg)
UBO81_RINGS = ((0.0, 1, 0.0), (15.0, 6, 0.0), (30.0, 12, 0.0), (45.0, 18, 0.0),
               (60.0, 20, 0.0), (75.0, 24, 0.0))
UBO151_RINGS = ((0.0, 1, 0.0), (11.0, 6, 15.0), (23.5, 12, 0.0), (30.0, 12, 15.0),
                (37.5, 12, 0.0), (45.0, 18, 0.0), (52.5, 18, 7.5), (60.0, 24, 0.0),
                (67.5, 24, 7.5), (75.0, 24, 0.0))


def paraboloid(x, y, z):
    """Paraboloid map of unit vectors: returns (u, v) = (x, y) / (1 + z).

    Works on Python floats and on Dr.Jit arrays alike.  Directions below the
    horizon (z <= -1 + eps) are clamped so the map stays finite.
    """
    if isinstance(z, (int, float)):
        d = max(1.0 + z, 1e-6)
    else:
        import drjit as dr
        d = dr.maximum(1.0 + z, 1e-6)
    return x / d, y / d


def from_paraboloid(u, v):
    """Inverse paraboloid map: (u, v) -> unit vector (x, y, z)."""
    r2 = u * u + v * v
    s = 1.0 / (1.0 + r2)
    return 2.0 * u * s, 2.0 * v * s, (1.0 - r2) * s


@dataclass(frozen=True)
class Directions:
    """An ordered set of measured directions (theta, phi in degrees)."""

    theta: tuple
    phi: tuple

    def __post_init__(self):
        th = tuple(float(t) for t in self.theta)
        ph = tuple(float(p) for p in self.phi)
        if len(th) != len(ph):
            raise BTFError(None, f"direction table has {len(th)} thetas but {len(ph)} phis")
        if len(th) == 0:
            raise BTFError(None, "direction table is empty")
        for i, (t, p) in enumerate(zip(th, ph)):
            if not (math.isfinite(t) and math.isfinite(p)):
                raise BTFError(None, f"direction {i} is not finite: theta={t}, phi={p}")
            if t < 0.0 or t > 90.0:
                raise BTFError(None, f"direction {i} has theta={t} deg outside [0, 90]")
        object.__setattr__(self, "theta", th)
        object.__setattr__(self, "phi", ph)

    # -- construction ---------------------------------------------------------
    @classmethod
    def from_rings(cls, rings) -> "Directions":
        """Rings of (theta, count, phi offset): phi steps evenly from the offset."""
        th, ph = [], []
        for t, n, off in rings:
            for k in range(n):
                th.append(t)
                ph.append((off + 360.0 * k / n) % 360.0)
        return cls(tuple(th), tuple(ph))

    @classmethod
    def ubo81(cls) -> "Directions":
        """The 81 directions of UBO2003 / ATRIUM, in their index order."""
        return cls.from_rings(UBO81_RINGS)

    @classmethod
    def ubo151(cls) -> "Directions":
        """The 151 directions of UBO2014 ("dome 1"), in their index order."""
        return cls.from_rings(UBO151_RINGS)

    @classmethod
    def from_radians(cls, theta, phi) -> "Directions":
        """Build from radians (as stored in UBO2014 files); phi wrapped to [0, 360)."""
        return cls(tuple(math.degrees(t) for t in theta),
                   tuple(math.degrees(p) % 360.0 for p in phi))

    @classmethod
    def from_vectors(cls, xyz) -> "Directions":
        """Build from a sequence of (x, y, z) vectors (normalised here)."""
        th, ph = [], []
        for x, y, z in xyz:
            n = math.sqrt(x * x + y * y + z * z)
            if not n > 0:
                raise BTFError(None, "zero-length direction vector")
            th.append(math.degrees(math.acos(max(-1.0, min(1.0, z / n)))))
            ph.append(math.degrees(math.atan2(y, x)) % 360.0)
        return cls(tuple(th), tuple(ph))

    @classmethod
    def named(cls, name: str) -> "Directions":
        """``ubo81``, ``ubo151``, or a JSON file (see :meth:`from_json`)."""
        if name == "ubo81":
            return cls.ubo81()
        if name == "ubo151":
            return cls.ubo151()
        return cls.from_json(name)

    @classmethod
    def from_json(cls, path) -> "Directions":
        """Read ``{"theta": [...], "phi": [...]}`` (degrees) or ``[[theta, phi], ...]``."""
        try:
            with open(path, "r", encoding="utf-8") as f:
                data = json.load(f)
        except (OSError, ValueError) as e:
            raise BTFError(path, f"cannot read direction table: {e}") from None
        try:
            if isinstance(data, dict):
                return cls(tuple(data["theta"]), tuple(data["phi"]))
            return cls(tuple(d[0] for d in data), tuple(d[1] for d in data))
        except BTFError as e:
            raise BTFError(path, e.problem) from None
        except (KeyError, TypeError, IndexError, ValueError) as e:
            raise BTFError(path, f"direction table is malformed ({e!r})") from None

    def to_json(self) -> dict:
        return {"theta": list(self.theta), "phi": list(self.phi)}

    # -- queries --------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.theta)

    def xyz(self) -> list:
        """Unit vectors as a list of Python (x, y, z) tuples."""
        out = []
        for t, p in zip(self.theta, self.phi):
            tr, pr = math.radians(t), math.radians(p)
            out.append((math.sin(tr) * math.cos(pr), math.sin(tr) * math.sin(pr), math.cos(tr)))
        return out

    @property
    def vectors(self):
        """Unit vectors as a compute-backend tensor of shape [n, 3]."""
        flat = [c for v in self.xyz() for c in v]
        return C.tensor(flat, (len(self), 3))

    def paraboloid(self) -> list:
        """Paraboloid coordinates (u, v) of every direction, as Python tuples."""
        return [paraboloid(x, y, z) for x, y, z in self.xyz()]

    def index_of(self, theta: float, phi: float, tol: float = 0.51) -> int:
        """Index of the direction within ``tol`` degrees of (theta, phi), else -1.

        phi is ignored at the pole (theta ~ 0), where it is meaningless.
        """
        for i, (t, p) in enumerate(zip(self.theta, self.phi)):
            if abs(t - theta) > tol:
                continue
            if t < 1e-3 and theta < 1e-3:
                return i
            dp = abs((p - phi + 180.0) % 360.0 - 180.0)
            if dp <= tol:
                return i
        return -1

    def same_as(self, other: "Directions", tol: float = 1e-3) -> bool:
        """True when both tables list the same directions in the same order."""
        if len(self) != len(other):
            return False
        for a, b in zip(self.xyz(), other.xyz()):
            if sum((p - q) ** 2 for p, q in zip(a, b)) > tol * tol:
                return False
        return True
