"""The proposal-source protocol and its registry.

A *proposal source* turns one KITTI frame into 2D boxes: ``propose(frame) -> kitti.Boxes2D`` with
xyxy in image_2 pixels (0-based, continuous coordinates), a score in [0, 1] and a class id into
`kitti.PAPER_CLASSES`. Sources are named on the command line by a *spec* ``NAME`` or ``NAME:ARG``
(the argument is everything after the first colon, e.g. ``gt:jitter=0.1,seed=3`` or
``file:/path/to/dets``).

The registry maps a name to a *factory* ``factory(arg: str | None, **kw) -> ProposalSource``. Built-in
sources register themselves in `proposals/__init__.py`; other packages add theirs through the entry-point
group ``frustal.proposals`` (in their pyproject: ``[project.entry-points."frustal.proposals"]
mydet = "mypkg.det:make_detector"``), loaded lazily, only when the name is asked for, so a broken plugin
never breaks the built-in sources.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib import metadata
from typing import Protocol, runtime_checkable

from kitti import Boxes2D, Frame

ENTRY_POINT_GROUP = "frustal.proposals"


@runtime_checkable
class ProposalSource(Protocol):
    """Anything with a ``name`` and ``propose(frame) -> Boxes2D``.

    propose: boxes (N, 4) xyxy in image_2 pixels of ``frame.image``, scores (N,), classes (N,) ids into
    `kitti.PAPER_CLASSES`. Zero boxes is a valid answer. Classes the source cannot map to a paper class
    are dropped by the source (never returned with id -1).
    """

    name: str

    def propose(self, frame: Frame) -> Boxes2D: ...


SourceFactory = Callable[..., ProposalSource]

_REGISTRY: dict[str, SourceFactory] = {}


def register_source(name: str, factory: SourceFactory | None = None):
    """Register ``factory(arg, **kw) -> ProposalSource`` under ``name``; usable as a decorator.

    A name already registered (built in or by an entry point) is a ValueError, so two plugins can never
    silently shadow each other. Names may not contain ':' (it separates the name from its argument).
    """
    if not name or ":" in name:
        raise ValueError(f"proposal source name {name!r}: must be non-empty and contain no ':'")

    def _register(f: SourceFactory) -> SourceFactory:
        if name in _REGISTRY:
            raise ValueError(f"proposal source {name!r} is already registered ({_REGISTRY[name]!r})")
        _REGISTRY[name] = f
        return f

    return _register if factory is None else _register(factory)


def unregister_source(name: str) -> None:
    """Remove a source registered with `register_source` (tests and interactive use)."""
    _REGISTRY.pop(name, None)


def _entry_points() -> dict[str, metadata.EntryPoint]:
    """Entry points of group ``frustal.proposals`` by name (read fresh: cheap, and plugins installed
    at run time are seen). Two distributions offering the same name is a ValueError."""
    found: dict[str, metadata.EntryPoint] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name in found and found[ep.name].value != ep.value:
            raise ValueError(
                f"proposal source {ep.name!r} is offered by two entry points: "
                f"{found[ep.name].value} and {ep.value}"
            )
        found[ep.name] = ep
    return found


def list_sources() -> list[str]:
    """Names of every known source: the built-in ones and those of entry points, sorted."""
    return sorted(set(_REGISTRY) | set(_entry_points()))


def _check_clash(name: str, eps: dict[str, metadata.EntryPoint]) -> None:
    if name in _REGISTRY and name in eps:
        raise ValueError(
            f"proposal source {name!r} is registered twice: built in and by entry point {eps[name].value}"
        )


def parse_spec(spec: str) -> tuple[str, str | None]:
    """``"NAME:ARG"`` -> ``("NAME", "ARG")``; ``"NAME"`` -> ``("NAME", None)``."""
    name, sep, arg = spec.strip().partition(":")
    return name, (arg if sep else None)


def get_source(spec: str, **kw) -> ProposalSource:
    """Build the source a spec names, e.g. ``get_source("gt:jitter=0.1,seed=3")``.

    kw are passed to the factory (they complement / override options given in the spec). An unknown
    name is a ValueError listing every known name.
    """
    name, arg = parse_spec(spec)
    eps = _entry_points()
    _check_clash(name, eps)
    factory = _REGISTRY.get(name)
    if factory is None:
        if name not in eps:
            raise ValueError(
                f"unknown proposal source {name!r} (spec {spec!r}); known: {', '.join(list_sources())}"
            )
        try:
            factory = eps[name].load()
        except Exception as e:  # a plugin's import error: say which plugin
            raise ValueError(
                f"proposal source {name!r}: cannot load entry point {eps[name].value} ({e})"
            ) from e
    source = factory(arg, **kw)
    if not isinstance(source, ProposalSource):
        raise TypeError(
            f"proposal source {name!r}: factory returned {type(source).__name__}, "
            "which has no name / propose(frame)"
        )
    return source


def parse_options(arg: str | None, where: str) -> dict[str, str]:
    """``"a=1,b=x"`` -> ``{"a": "1", "b": "x"}`` (values stay strings); a part without '=' or a repeated
    key is a ValueError naming ``where`` (the spec)."""
    out: dict[str, str] = {}
    if not arg:
        return out
    for part in arg.split(","):
        part = part.strip()
        if not part:
            continue
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"{where}: option {part!r} is not KEY=VALUE")
        if key in out:
            raise ValueError(f"{where}: option {key!r} given twice")
        out[key] = value.strip()
    return out
