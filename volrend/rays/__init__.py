"""Ray families: the ray casters, each behind one object that names the stages it reads,
builds its kernel's inputs from them and casts rays.

A family is registered beside the others (:func:`register`); the renderer takes the
first registered family whose ``applies(scene)`` is true, so adding one (a projection
mode, a GPU back end) needs no edit to the renderer or the planner.  Built in:

``hybrid``
    Polygons (ray-traced, §5.2.1) inside the volume, with edge supersampling.
``composite``
    Front-to-back compositing of shaded samples (eq. 2.11): brute force (ch. 2) or
    hierarchical enumeration (§3.2.1), with adaptive termination (§3.2.2).
"""

from __future__ import annotations

from types import SimpleNamespace

_FAMILIES: list = []


class RayFamily:
    """What a ray caster provides to the renderer (subclass it and :func:`register` it).

    Attributes
    ----------
    name : str
    stages : tuple of str
        Stages the family reads; the planner brings them (and what they read) up to
        date and skips the rest.
    """

    name = ""
    stages: tuple = ()

    def applies(self, scene) -> bool:
        """True when this family draws ``scene``."""
        raise NotImplementedError

    def inputs(self, renderer, scene, plan):
        """The kernel inputs for ``scene`` (a frozen dataclass) from the plan's results."""
        raise NotImplementedError

    def cast_into(self, renderer, scene, inputs, pixels, rgba, depth, counts, scatter) -> None:
        """Cast the rays of flat pixel indices ``pixels`` (see :meth:`Renderer.cast_into`)."""
        raise NotImplementedError

    def render(self, renderer, scene, prepared):
        """A full frame: ``(rgba (n, 4), depth (n,), counts (n, 3), extra stats dict)``, or
        None to let the renderer cast every pixel once with :meth:`cast_into`."""
        return None


def register(family: RayFamily, first: bool = True) -> None:
    """Add a ray family; ``first`` puts it before those registered so far (tried first)."""
    if any(f.name == family.name for f in _FAMILIES):
        raise ValueError(f"ray family {family.name!r} is registered twice")
    if first:
        _FAMILIES.insert(0, family)
    else:
        _FAMILIES.append(family)


def families() -> tuple:
    """The registered families, in the order they are tried."""
    return tuple(_FAMILIES)


def family_for(scene) -> RayFamily:
    """The first registered family that draws ``scene``."""
    for family in _FAMILIES:
        if family.applies(scene):
            return family
    raise ValueError("no ray family draws this scene")  # the composite family draws every scene


def results_view(plan, source):
    """The plan's results where stage helpers (``working_volume`` ...) expect a context."""
    return SimpleNamespace(inputs=plan.results, source=source)


def _register_builtins():
    from .composite import CompositeFamily
    from .hybrid import HybridFamily

    register(CompositeFamily(), first=False)
    register(HybridFamily(), first=True)


_register_builtins()
