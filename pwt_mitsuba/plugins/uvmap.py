"""Texture coordinates of a lookup: :class:`UVMap` (the ``to_uv`` / ``uv_scale``
parameters of both BSDFs).  Must be used after ``mi.set_variant``."""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from ..errors import BTFError

__all__ = ["UVMap"]


class UVMap:
    """Texture-coordinate transform from ``to_uv`` (a transform) or ``uv_scale``.

    ``uv_scale`` takes one number or "su, sv"; ``to_uv`` an affine transform
    as for Mitsuba's ``bitmap`` texture.  Both may not be given together.
    """

    def __init__(self, props, plugin: str):
        has_t = "to_uv" in props
        has_s = "uv_scale" in props
        if has_t and has_s:
            raise BTFError(None, f"{plugin}: give either 'to_uv' or 'uv_scale', not both")
        self.su, self.sv, self.ou, self.ov = 1.0, 1.0, 0.0, 0.0
        self.m = None
        if has_s:
            val = props.get("uv_scale")
            if isinstance(val, str):
                parts = [p for p in val.replace(",", " ").split() if p]
                try:
                    nums = [float(p) for p in parts]
                except ValueError:
                    raise BTFError(None, f"{plugin}: uv_scale {val!r} is not a number") from None
            else:
                nums = [float(val)]
            if len(nums) == 1:
                nums = nums * 2
            if len(nums) != 2 or not all(math.isfinite(x) and x != 0 for x in nums):
                raise BTFError(None, f"{plugin}: uv_scale must be one or two non-zero numbers")
            self.su, self.sv = nums
        if has_t:
            t = props.get("to_uv")
            M = t.matrix
            # 3x3 (ScalarTransform3f) or 4x4 (ScalarTransform4f): take the 2-D affine part
            n = 3 if dr.shape(M)[0] == 3 else 4
            last = n - 1
            self.m = ((float(M[0][0]), float(M[0][1]), float(M[0][last])),
                      (float(M[1][0]), float(M[1][1]), float(M[1][last])))

    def __call__(self, uv):
        if self.m is not None:
            (a, b, c), (d, e, f) = self.m
            return mi.Point2f(a * uv.x + b * uv.y + c, d * uv.x + e * uv.y + f)
        return mi.Point2f(uv.x * self.su + self.ou, uv.y * self.sv + self.ov)

    def linear(self, d):
        """The transform's linear part applied to the uv differential ``d`` (a footprint
        vector: the offset is left out)."""
        if self.m is not None:
            (a, b, _), (c, e, _) = self.m
            return mi.Point2f(a * d.x + b * d.y, c * d.x + e * d.y)
        return mi.Point2f(d.x * self.su, d.y * self.sv)

    def __repr__(self):
        if self.m is not None:
            return f"to_uv={self.m}"
        return f"uv_scale=({self.su:g}, {self.sv:g})"
