"""2D region proposals: the `ProposalSource` protocol, its registry, and the built-in sources.

Specs (the ``--proposals`` argument of every command):

- ``gt[:jitter=F,seed=S,min_height=H]``: the labelled boxes (oracle; see `proposals.gt`).
- ``pretrained`` or ``pretrained:CARD.yaml``: an OpenCV-DNN image detector described by a model card;
  plain ``pretrained`` is frustal's own detector (``proposals/models/frustal_det.yaml``; see
  `proposals.dnn`).
- ``file:PATH``: detections read from a frustum-pointnets ``rgb_detection_*.txt`` file or a folder of
  KITTI result files (see `proposals.filesource`).

Other packages add sources through the entry-point group ``frustal.proposals``.
"""

from __future__ import annotations

from proposals.base import (
    ENTRY_POINT_GROUP,
    ProposalSource,
    get_source,
    list_sources,
    parse_spec,
    register_source,
    unregister_source,
)
from proposals.gt import GroundTruthSource, make_gt_source

register_source("gt", make_gt_source)


def _make_file_source(arg: str | None = None, **kw) -> ProposalSource:
    from proposals.filesource import make_file_source  # lazy: keeps `import proposals` light

    return make_file_source(arg, **kw)


def _make_pretrained_source(arg: str | None = None, **kw) -> ProposalSource:
    from proposals.dnn import make_dnn_source  # lazy: cv2 is imported only when a model is used

    return make_dnn_source(arg, **kw)


register_source("file", _make_file_source)
register_source("pretrained", _make_pretrained_source)

__all__ = [
    "ENTRY_POINT_GROUP",
    "GroundTruthSource",
    "ProposalSource",
    "get_source",
    "list_sources",
    "make_gt_source",
    "parse_spec",
    "register_source",
    "unregister_source",
]
