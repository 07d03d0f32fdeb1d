"""The proposal-source protocol and its registry.

A *proposal source* turns one KITTI frame into 2D boxes: ``propose(frame) -> kitti.Boxes2D`` with
xyxy in image_2 pixels (0-based, continuous coordinates), a score in [0, 1] and a class id into
`kitti.PAPER_CLASSES`. Sources are named on the command line by a *spec* ``NAME`` or ``NAME:ARG``
(the argument is everything after the first colon, e.g. ``gt:jitter=0.1,seed=3`` or
``file:/path/to/dets``).

The registry (`SOURCES`, a `core.registry.Registry`) maps a name to a *factory*
``factory(arg: str | None, **kw) -> ProposalSource``. Built-in sources register themselves in
`proposals/__init__.py`; other packages add theirs through the entry-point group ``frustal.proposals``
(in their pyproject: ``[project.entry-points."frustal.proposals"] mydet = "mypkg.det:make_detector"``),
loaded lazily, only when the name is asked for, so a broken plugin never breaks the built-in sources.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

from core.registry import Registry
from kitti import Boxes2D, Frame

ENTRY_POINT_GROUP = "frustal.proposals"


@runtime_checkable
class ProposalSource(Protocol):
    """Anything with a ``name`` and ``propose(frame) -> Boxes2D``.

    propose: boxes (N, 4) xyxy in image_2 pixels of ``frame.image``, scores (N,), classes (N,) ids into
    `kitti.PAPER_CLASSES`. Zero boxes is a valid answer. Classes the source cannot map to a paper class
    are dropped by the source (never returned with id -1).
    """

    @property
    def name(self) -> str: ...  # an attribute (or a frozen dataclass field) does

    def propose(self, frame: Frame) -> Boxes2D: ...


SourceFactory = Callable[..., ProposalSource]

SOURCES: Registry[SourceFactory] = Registry(
    "proposal source", entry_point_group=ENTRY_POINT_GROUP, same_object_ok=False, forbidden=":"
)
"""Source name -> factory; built-in sources register in `proposals/__init__.py`, plug-ins by entry point."""


def register_source(name: str, factory: SourceFactory | None = None):
    """Register ``factory(arg, **kw) -> ProposalSource`` under ``name``; usable as a decorator.

    A name already registered (built in or by an entry point) is a ValueError, so two plugins can never
    silently shadow each other. Names may not contain ':' (it separates the name from its argument).
    """
    return SOURCES.register(name, factory)


def unregister_source(name: str) -> None:
    """Remove a source registered with `register_source` (tests and interactive use)."""
    SOURCES.unregister(name)


def list_sources() -> list[str]:
    """Names of every known source: the built-in ones and those of entry points, sorted."""
    return SOURCES.names()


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
    source = SOURCES.get(name)(arg, **kw)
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
