"""The ray family interface and registry (see :mod:`volrend.rays`)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from types import SimpleNamespace

_FAMILIES: list = []


class RayFamily(ABC):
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

    @abstractmethod
    def applies(self, scene) -> bool:
        """True when this family draws ``scene``."""

    @abstractmethod
    def inputs(self, renderer, scene, plan):
        """The kernel inputs for ``scene`` (a frozen dataclass) from the plan's results."""

    @abstractmethod
    def cast_into(self, renderer, scene, inputs, pixels, rgba, depth, counts, scatter) -> None:
        """Cast the rays of flat pixel indices ``pixels`` (see :meth:`Renderer.cast_into`)."""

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


def unregister(name: str) -> None:
    """Remove the family called ``name`` (an error when there is none)."""
    for i, f in enumerate(_FAMILIES):
        if f.name == name:
            del _FAMILIES[i]
            return
    raise ValueError(f"no ray family {name!r}; registered: {', '.join(f.name for f in _FAMILIES)}")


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
