"""A projective-sampling depth integrator for Mitsuba 3 (silhouette-correct gradients).

Per camera ray the integrator returns three channels as its "radiance":

* channel 0: 1 where the ray hits a *dynamic* (differentiable) mesh, else 0;
* channel 1: 1 where the ray hits anything (dynamic or static geometry), else 0;
* channel 2: the camera-space z of the hit point (0 on a miss).

With a box pixel filter the film therefore holds, per pixel, the object coverage,
the total coverage and the coverage-weighted z. Interior derivatives come from
automatic differentiation of the attached ``ray_intersect``; derivatives due to
silhouettes moving across pixels come from Mitsuba's projective sampling of the
primarily visible silhouette (``PSIntegrator``), for which
:meth:`sample_radiance_difference` returns "foreground minus background": the
silhouette point's values minus those of the surface seen just past it. There is
no indirect term (depth has no secondary visibility) and no radiative backprop.

Integrator properties: ``sppc`` (interior samples per pixel), ``sppp``
(silhouette samples per pixel, 0 disables the silhouette term).
"""

from __future__ import annotations

from catpose import backend

__all__ = ["INTEGRATOR_NAME", "register_depth_integrator"]

INTEGRATOR_NAME = "catpose_depth"
_registered = False


def register_depth_integrator() -> str:
    """Register the integrator with Mitsuba (idempotent); returns its plugin name."""
    global _registered
    if _registered:
        return INTEGRATOR_NAME
    mi = backend.mitsuba()
    dr = backend.drjit()
    from mitsuba.ad.integrators.common import PSIntegrator

    class DepthIntegrator(PSIntegrator):
        """See the module docstring."""

        def __init__(self, props):
            super().__init__(props)
            self.max_depth = 1
            self.rr_depth = 1
            self.radiative_backprop = False
            self.sppi = 0
            self.static_ids: list[int] = []

        def _static(self, shape):
            flag = mi.Bool(False)
            if self.static_ids:
                ids = dr.reinterpret_array(mi.UInt32, shape)
                for shape_id in self.static_ids:
                    flag |= ids == dr.opaque(mi.UInt32, shape_id)
            return flag

        def _channels(self, si, active):
            hit = active & si.is_valid()
            is_object = hit & ~self._static(si.shape)
            one, zero = mi.Float(1.0), mi.Float(0.0)
            values = mi.Spectrum(
                dr.select(is_object, one, zero),
                dr.select(hit, one, zero),
                dr.select(hit, si.p.z, zero),
            )
            return values, hit

        def sample(
            self, mode, scene, sampler, ray, depth, δL, state_in, active,
            project=False, si_shade=None, **kwargs,
        ):  # fmt: skip
            del depth, δL, state_in, kwargs
            primal = mode == dr.ADMode.Primal
            # Everything from the intersection on must stay inside resume_grad: the
            # caller suspends AD, and work done after leaving this block is detached.
            with dr.resume_grad(when=not primal):
                if si_shade is not None:
                    si = si_shade
                else:
                    si = scene.ray_intersect(
                        ray, ray_flags=mi.RayFlags.All, coherent=True, active=active
                    )
                values, hit = self._channels(si, active)
            return values, hit, [], [] if project else None

        def sample_radiance_difference(self, scene, ss, curr_depth, sampler, wavelengths, active):
            del curr_depth, sampler
            behind = scene.ray_intersect(
                ss.spawn_ray(wavelengths), ray_flags=mi.RayFlags.All, coherent=False, active=active
            )
            background, _ = self._channels(behind, active)
            # Silhouette samples lie on dynamic meshes only (static ones carry no gradient).
            foreground = mi.Spectrum(1.0, 1.0, ss.p.z)
            difference = foreground - background
            return difference, active & (dr.max(dr.abs(difference)) > 0)

        def sample_importance(self, scene, sensor, ss, max_depth, sampler, wavelengths, active):
            raise RuntimeError("the catpose depth integrator has no indirect silhouette term")

        def to_string(self):
            return f"CatposeDepthIntegrator[sppc={self.sppc}, sppp={self.sppp}]"

    mi.register_integrator(INTEGRATOR_NAME, lambda props: DepthIntegrator(props))
    _registered = True
    return INTEGRATOR_NAME
