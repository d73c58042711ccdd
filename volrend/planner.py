"""The planner: a declarative graph of cached stages (thesis §2.4).

A :class:`Stage` declares its name, the scene fields it reads, the upstream stages it
reads, when the scene calls for it, and a compute function that returns a named,
frozen result.  Nothing else decides what is recomputed: the :class:`Planner` derives
each stage's key from those declarations (the values of its scene fields and the keys
of its inputs), reuses a stage whose key did not change, skips a stage the scene does
not call for or that nothing asked for asks for, and reports every decision.

Adding a capability means adding a stage (and a ray family, :mod:`volrend.rays`) to
the graph; the machinery here never changes::

    Stage("gradient", compute=gradient, inputs=("working_volume",))
    Stage("opacity_blur", compute=blur, fields=("sampling.opacity_blur",), inputs=("opacity",),
          when=lambda scene: scene.sampling.opacity_blur > 0)

A stage with ``keyed_by_value=True`` hands its *result* to its dependents' keys
instead of its own key: cheap per-frame stages (the lights' world directions) then
invalidate their dependents only when the values really change, not whenever the
fields they were computed from do (a head light's direction follows the camera; with
fixed lights a camera move leaves the shading alone).
"""

from __future__ import annotations

import operator
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

COMPUTED = "computed"
REUSED = "reused"
SKIPPED = "skipped"


def scene_value(scene, path: str):
    """The value at a dotted attribute path of a scene (``"sampling.step"``)."""
    value = scene
    for part in path.split("."):
        value = getattr(value, part)
    return value


@dataclass(frozen=True)
class Stage:
    """One cached step of the pipeline.

    Parameters
    ----------
    name : str
        Unique name; the key in :attr:`RenderStats.stages`.
    compute : callable(StageContext) -> object
        Returns the stage's result (a frozen dataclass, an array, ...).
    fields : tuple of str
        Dotted scene attribute paths the result depends on (``"classification.opacity_parameters"``).
    inputs : tuple of str
        Upstream stages whose results it reads (each must be declared before it).
        A skipped input reads as ``None``.
    when : callable(scene) -> bool, optional
        Whether the scene calls for the stage; otherwise it is skipped (and not kept).
    keyed_by_value : bool
        Dependents key on this stage's result (which must be hashable) rather than on
        its key.
    description : str
        One line for the documentation.
    """

    name: str
    compute: Callable
    fields: tuple = ()
    inputs: tuple = ()
    when: Callable | None = None
    keyed_by_value: bool = False
    description: str = ""


class StageGraph:
    """Stages in dependency order; checks that every input is declared before its use
    (so the graph has no cycles) and that names are unique."""

    def __init__(self, stages=()):
        self._stages: dict = {}
        self._getters: dict = {}
        self._closures: dict = {}
        for stage in stages:
            self.register(stage)

    def register(self, stage: Stage) -> None:
        """Add a stage after the ones already registered."""
        if stage.name in self._stages:
            raise ValueError(f"stage {stage.name!r} is registered twice")
        missing = [i for i in stage.inputs if i not in self._stages]
        if missing:
            raise ValueError(f"stage {stage.name!r} reads {', '.join(missing)}, which must be registered before it")
        self._stages[stage.name] = stage
        self._getters[stage.name] = tuple(operator.attrgetter(f) for f in stage.fields)
        self._closures.clear()

    def field_getters(self, name: str) -> tuple:
        """Callables reading the stage's declared scene fields from a scene."""
        return self._getters[name]

    def __getitem__(self, name: str) -> Stage:
        return self._stages[name]

    def __contains__(self, name) -> bool:
        return name in self._stages

    def __iter__(self):
        return iter(self._stages.values())

    @property
    def names(self) -> tuple:
        return tuple(self._stages)

    def closure(self, wanted) -> frozenset:
        """The names of ``wanted`` and every stage they read, directly or not."""
        wanted = tuple(wanted)
        found = self._closures.get(wanted)
        if found is None:
            out, todo = set(), list(wanted)
            while todo:
                name = todo.pop()
                if name not in out:
                    out.add(name)
                    todo.extend(self._stages[name].inputs)
            found = self._closures[wanted] = frozenset(out)
        return found


@dataclass
class StageContext:
    """What a stage's compute function sees.

    Attributes
    ----------
    scene : Scene
    source : Volume
        The renderer's volume as given.
    inputs : mapping of str to object
        Results of the stage's declared inputs (``None`` for a skipped one).
    previous : object or None
        This stage's outdated result, whose buffers may be overwritten (its key just
        changed, so nothing reads it any more).
    workspace : dict
        Scratch storage of this stage that lives as long as the renderer (grown
        buffers reused from one computation to the next).
    settings : mapping
        The renderer's fixed settings (``lut_bins``, ``reference_spacing``).
    """

    scene: Any
    source: Any
    inputs: Mapping
    previous: Any
    workspace: dict
    settings: Mapping

    def __getitem__(self, name):
        return self.inputs[name]


@dataclass(frozen=True)
class Plan:
    """The results of one planner run: stage name → result (``None`` for skipped ones),
    and stage name → ``"computed"``/``"reused"``/``"skipped"``, with compute times (ms)."""

    results: Mapping
    status: Mapping
    times_ms: Mapping = field(default_factory=dict)

    def __getitem__(self, name):
        return self.results[name]


class Planner:
    """Runs a :class:`StageGraph` for one volume, keeping every stage's last result.

    Parameters
    ----------
    graph : StageGraph
    source : Volume
    settings : mapping
        Passed to every stage as :attr:`StageContext.settings`.

    Attributes
    ----------
    counters : collections.Counter
        Computations per stage over the planner's life.
    """

    def __init__(self, graph: StageGraph, source, settings: Mapping):
        self.graph = graph
        self.source = source
        self.settings = dict(settings)
        self.counters: Counter = Counter()
        self._keys: dict = {}
        self._results: dict = {}
        self._workspaces: dict = {}

    def run(self, scene, wanted) -> Plan:
        """Bring the stages in ``wanted`` (and what they read) up to date for ``scene``.

        Every registered stage appears in the plan's status: ``"skipped"`` when the
        scene does not call for it or nothing wanted reads it.
        """
        graph = self.graph
        needed = graph.closure(wanted)
        results, status, times = {}, {}, {}
        dependency_key = {}
        for stage in graph:
            name = stage.name
            if name not in needed or (stage.when is not None and not stage.when(scene)):
                status[name] = SKIPPED
                results[name] = None
                dependency_key[name] = None
                if name in self._keys:  # not kept: a later scene that needs it again computes it
                    del self._keys[name]
                    self._results.pop(name, None)
                continue
            key = (tuple(get(scene) for get in graph.field_getters(name)),
                   tuple(dependency_key[i] for i in stage.inputs))
            if name in self._keys and self._keys[name] == key:
                status[name] = REUSED
            else:
                t = time.perf_counter()
                context = StageContext(scene, self.source, {i: results[i] for i in stage.inputs},
                                       self._results.get(name), self._workspaces.setdefault(name, {}), self.settings)
                self._results[name] = stage.compute(context)
                self._keys[name] = key
                self.counters[name] += 1
                status[name] = COMPUTED
                times[name] = 1e3 * (time.perf_counter() - t)
            results[name] = self._results[name]
            dependency_key[name] = (name, results[name]) if stage.keyed_by_value else (name, key)
        return Plan(results, status, times)

    def result(self, name):
        """The last result of stage ``name``, or None when it is not held."""
        return self._results.get(name)

    def holds(self, name) -> bool:
        """True when the stage's result is kept for reuse."""
        return name in self._keys

    def invalidate(self, name=None) -> None:
        """Forget one stage's result (or every stage's when ``name`` is None)."""
        if name is None:
            self._keys.clear()
            self._results.clear()
        else:
            self._keys.pop(name, None)
            self._results.pop(name, None)
