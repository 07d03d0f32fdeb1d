"""The ``frustal`` command line: one entry point, one subcommand a stage.

Each subcommand lives beside its stage as a pair of functions ``configure_<name>(parser)`` and
``run_<name>(args) -> int``; the table below names the module, which is imported only when its command
runs, so ``frustal --help`` stays fast and a broken stage never breaks the others.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from core.allocator import keep_freed_memory
from core.version import __version__

# name -> (module, function suffix, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str, str]] = {
    "synth": ("kitti.synth.cli", "synth", "generate a synthetic KITTI-format dataset"),
    "viz": ("kitti.viz", "viz", "draw a frame: image with projected LiDAR and boxes, bird's-eye view"),
    "propose": ("proposals.cli", "propose", "run a proposal source, write KITTI result files"),
    "recall": ("proposals.cli", "recall", "recall of the proposal stage (the paper's Table II)"),
    "train-proposer": ("proposals.cli", "train_proposer", "train and export frustal's own 2D detector"),
    "extract": ("frustum.cli", "extract", "proposals + point clouds -> frustum sample store"),
    "train": ("detector.cli", "train", "train the LiDAR ConvNet (the fully trained reference)"),
    "train-heading": ("detector.cli", "train_heading", "fit a heading output onto a trained network"),
    "train-box": ("detector.cli", "train_box", "train the box stage: 3D boxes from the frustums' points"),
    "train-refine": (
        "detector.cli",
        "train_refine",
        "add a box refinement to a box stage",
    ),
    "detect": ("detector.cli", "detect", "proposals -> frustums -> ConvNet -> KITTI result files"),
    "active": ("active.cli", "active", "run active-learning experiments (and people-in-the-loop)"),
    "label": ("active.labelling.cli", "label", "serve the labelling page: a person answers a run's queries"),
    "report": ("eval.cli", "report", "tables and figures of an active-learning run"),
    "savings": ("eval.cli", "savings", "Table I's savings with bootstrap intervals, per data set and pooled"),
    "evaluate": (
        "eval.cli",
        "evaluate",
        "KITTI's 2D / BEV / 3D AP and AOS of a folder of result files, and the heading's error",
    ),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="frustal",
        description="Deep active learning for a LiDAR 3D object detector (Feng et al., IV 2019).",
    )
    parser.add_argument("--version", action="version", version=f"frustal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_module, _fn, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SUBCOMMANDS:
        parser = build_parser()
        if not argv:
            parser.print_help()
            return 2
        parser.parse_args(argv)  # prints the error (unknown command) or --help/--version and exits
        return 2
    name, rest = argv[0], argv[1:]
    module_name, fn, help_text = SUBCOMMANDS[name]
    keep_freed_memory()  # large torch buffers: no mmap + page faults per batch (core.allocator)
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"frustal {name}", description=help_text)
    getattr(module, f"configure_{fn}")(parser)
    args = parser.parse_args(rest)
    try:
        return int(getattr(module, f"run_{fn}")(args) or 0)
    except KeyboardInterrupt:
        print(f"frustal {name}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, RuntimeError) as e:
        # Bad input is a one-line error naming the file, not a traceback (OSError: a file that cannot be
        # read or written, a link refused by core.io).
        print(f"frustal {name}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
