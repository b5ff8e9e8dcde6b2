"""Synthetic BTFs: micro-geometry measured in Mitsuba like a real sample.

:func:`generate` builds a periodic height-field tile of a material
(:mod:`~encoder.synth.materials`; the built-ins' functions in
:mod:`~encoder.synth.builtin`, their patterns in :mod:`~encoder.synth.patterns`),
turns it into a tiled Mitsuba mesh
(:mod:`~encoder.synth.heightfield`) and measures it with a virtual
gonioreflectometer (:mod:`~encoder.synth.measure`): for every view and light
of a direction set, the rectified image of radiance toward the view under a
distant light of unit irradiance perpendicular to the light.  Values include
cos(theta_light), shadowing, masking and inter-reflection -- exactly what
Mitsuba's ``BSDF.eval`` returns (BSDF x cosine).  See ``docs/synthetic.md``.

The result is a :class:`~pwt_mitsuba.btf.BTF` whose views are measured when
first asked for (and cached), so writers stream it view by view.
:mod:`~encoder.synth.contact` draws a contact sheet of it.

Mitsuba's variant is global state: the generator sets ``llvm_ad_rgb`` (or
``scalar_rgb`` without LLVM) while it measures and restores the caller's
variant afterwards.

Example
-------
>>> btf = generate("flat", size=4, directions="fast13", spp=1, depth=1, progress=False)
>>> btf.n_views, btf.n_lights, btf.view(0).shape
(13, 13, (13, 4, 4, 3))
>>> "corduroy" in MATERIALS
True
"""

from __future__ import annotations

import drjit as dr  # noqa: F401  (the examples use it)

from pwt_mitsuba.btf import FunctionBTF
from pwt_mitsuba.directions import Directions
from pwt_mitsuba.errors import BTFError
from pwt_mitsuba.progress import Progress

from .materials import MATERIALS, Layer, Material, describe, from_images, material
from .materials import material as _material
from .measure import Measurement, default_variant, variant_scope

__all__ = ["generate", "direction_set", "SynthBTF", "MATERIALS", "Material", "Layer",
           "material", "from_images", "describe", "Measurement", "default_variant",
           "variant_scope", "REDUCED_SETS", "CONVENTION"]

#: Reduced direction sets for fast generation (theta deg, count, phi offset deg).
REDUCED_SETS = {
    "fast13": ((0.0, 1, 0.0), (30.0, 6, 0.0), (60.0, 6, 30.0)),
    "fast25": ((0.0, 1, 0.0), (22.5, 6, 0.0), (45.0, 8, 22.5), (67.5, 10, 0.0)),
}

#: The value convention, stored in every generated BTF's metadata.
CONVENTION = ("radiance toward the view under a distant light of unit irradiance measured "
              "perpendicular to the light; includes cos(theta_light), shadowing, masking and "
              "inter-reflection (= Mitsuba BSDF.eval, BSDF x cosine); rectified to the z=0 "
              "reference plane; row y along +y (texture v), column x along +x (texture u)")


def direction_set(spec) -> Directions:
    """Resolve a direction-set spec: a :class:`Directions`, ``"ubo81"``,
    ``"ubo151"``, ``"fast13"``, ``"fast25"`` or a JSON file."""
    if isinstance(spec, Directions):
        return spec
    if spec in REDUCED_SETS:
        return Directions.from_rings(REDUCED_SETS[spec])
    return Directions.named(str(spec))


class SynthBTF(FunctionBTF):
    """A generated BTF: views are measured on first access and cached.

    ``cache_mb`` bounds the cache; beyond it, only the latest view is kept
    (so a writer streaming the views never holds more than one).
    """

    format = "synthetic"

    def __init__(self, measurement: Measurement, view_dirs: Directions, light_dirs: Directions,
                 *, name: str, meta: dict, progress: bool = True, cache_mb: float = 256.0):
        self.measurement = measurement
        self._lights = light_dirs.xyz()
        self._views = view_dirs.xyz()
        self._cache = {}
        size = measurement.size
        view_mb = len(light_dirs) * size * size * 3 * 4 / 2 ** 20
        self._cache_all = view_mb * len(view_dirs) <= cache_mb
        self._progress = Progress(len(view_dirs), f"pwt-synth {name}: views",
                                  enabled=bool(progress))
        super().__init__(self._measure, view_dirs, light_dirs, size, size, name=name,
                         cosine_included=True, meta=meta)

    def _measure(self, i):
        t = self._cache.get(i)
        if t is not None:
            return t
        t = self.measurement.view(self._views[i], self._lights, seed_key=i)
        if not self._cache_all:
            self._cache.clear()
        self._cache[i] = t
        self._progress.update()
        return t


def generate(material="corduroy", size: int = 32, directions="ubo81", *,
             light_directions=None, spp: int = 16, depth: int = 3, seed: int = 0,
             progress: bool = True, mesh_res: int | None = None, variant: str | None = None,
             max_lanes: int = 1 << 21, **material_params) -> SynthBTF:
    """Generate a synthetic BTF of a material.

    Parameters
    ----------
    material : str or Material
        A built-in name (:data:`MATERIALS`) or a :class:`Material`.
    size : int
        Texels per side.
    directions : str or Directions
        View directions: ``"ubo81"``,
        ``"ubo151"``, ``"fast13"``, ``"fast25"``, a JSON file, or a
        :class:`Directions`.
    light_directions : same, optional
        Light directions (default: the view directions).
    spp, depth, seed : int
        Paths per texel, scattering events per path, random seed.
    progress : bool
        Print a progress line with ETA while measuring.
    mesh_res, variant, max_lanes
        See :class:`~encoder.synth.measure.Measurement`.
    **material_params
        Overrides of the built-in material's parameters.

    Returns
    -------
    SynthBTF
        Views ``[n_lights, size, size, 3]``, measured lazily.

    Example
    -------
    >>> b = generate("corduroy", size=8, directions="fast13", spp=2, depth=2, progress=False)
    >>> v = b.view(3)
    >>> bool(dr.all(v.array >= 0))
    True
    """
    if isinstance(material, Material) and not material_params:
        mat = material
    else:
        mat = _material(material, **material_params)
    vd = direction_set(directions)
    ld = vd if light_directions is None else direction_set(light_directions)
    for what, d in (("view", vd), ("light", ld)):
        bad = [t for t in d.theta if not 0.0 <= t < 89.5]
        if bad:
            raise BTFError(None, f"{what} directions must lie above the horizon "
                                 f"(theta < 89.5 degrees); got theta={bad[0]:g}")
    m = Measurement(mat, size=size, spp=spp, depth=depth, seed=seed, mesh_res=mesh_res,
                    variant=variant, max_lanes=max_lanes)
    meta = {"generator": "pwt-synth", "material": mat.to_json(), "spp": m.spp,
            "depth": m.depth, "seed": m.seed, "mesh_res": m.mesh_res,
            "albedo_res": m.albedo_res, "variant": m.variant, "convention": CONVENTION}
    return SynthBTF(m, vd, ld, name=mat.name, meta=meta, progress=progress)

