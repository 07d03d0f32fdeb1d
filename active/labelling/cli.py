"""``frustal label``: serve the labelling page of a run that a person labels.

    frustal label RUN [--strategy S --repeat R] [--data DATA] [--host 127.0.0.1] [--port 0] [--no-browser]
        [--max-body BYTES]

Prints the page's URL (with its token) and opens it in the browser where there is one. The ledger's cell
is locked while the page is served (``RUN/locks/<strategy>__r<repeat>.lock``: no ``frustal active query`` /
``label`` or a second page on that ledger meanwhile; the run's other cells are free). Ctrl-C ends it;
every submitted answer is already on disk, and the next start goes on where the person stopped.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

MAX_BODY = 1_000_000
"""The server's default body limit in bytes (`active.labelling.server.MAX_BODY`; not imported from there,
so that ``frustal label --help`` does not load the server)."""
MIN_BODY = 1024
"""The smallest body limit allowed: one answer (a type and a box) is a few hundred bytes."""


def configure_label(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", metavar="RUN", help="a run folder of frustal active --annotator person")
    parser.add_argument("--strategy", help="which ledger (default: the run's only strategy)")
    parser.add_argument("--repeat", type=int, default=0, help="which repeat (default 0)")
    parser.add_argument("--data", help="the KITTI-layout folder of the pool's frames (default: the run's)")
    parser.add_argument(
        "--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine)"
    )
    parser.add_argument("--port", type=int, default=0, help="port (default 0: a free one)")
    parser.add_argument("--no-browser", action="store_true", help="print the URL only")
    parser.add_argument(
        "--max-body",
        type=int,
        default=MAX_BODY,
        metavar="BYTES",
        help=f"the most bytes a request's body may have (default {MAX_BODY}; a larger one is refused, 413)",
    )


def _has_browser() -> bool:
    """A graphical browser can open: not on a bare terminal (where `webbrowser` would start a text one)."""
    return sys.platform in ("darwin", "win32") or bool(
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )


def run_label(args: argparse.Namespace) -> int:
    from active.cells import cell_lock
    from active.grid import load_run
    from active.labelling.desk import LabelDesk
    from active.labelling.server import DeskWorker, serve
    from active.runs import ledger_strategy, open_run

    if not Path(args.run).is_dir():
        raise ValueError(f"{args.run} is not a run folder")
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port {args.port}: must be 0..65535")
    if args.max_body < MIN_BODY:
        raise ValueError(f"--max-body {args.max_body}: must be at least {MIN_BODY} bytes (an answer's size)")

    def make_desk() -> LabelDesk:
        info, run = open_run(args.run, args.strategy, args.repeat)
        return LabelDesk(run, args.data or info.get("data"))

    def log(msg: str) -> None:
        print(f"frustal label: {msg}", flush=True)

    args.strategy = ledger_strategy(load_run(args.run)[0], args.run, args.strategy, args.repeat)
    with cell_lock(args.run, (args.strategy, args.repeat)):  # its ledger's only writer meanwhile
        worker = DeskWorker(make_desk, log=log)
        try:
            st = worker.state()
            if st["finished"]:
                log(f"{st['run']}: the run has all its steps; nothing to label")
                return 0

            if args.host not in ("127.0.0.1", "localhost", "::1"):
                log(f"binding {args.host}: other machines can reach the page; the token is its only guard")

            def ready(url: str) -> None:
                print(f"frustal label: {st['run']} step {st['step']}: {st['answered']} of {st['n']} answered")
                print(f"frustal label: open {url}", flush=True)
                if not args.no_browser and _has_browser():
                    import webbrowser

                    webbrowser.open(url)

            serve(worker, host=args.host, port=args.port, on_ready=ready, max_body=args.max_body)
        finally:
            if worker.training:
                log(
                    "waiting for the step's training to finish (its answers are saved: a second Ctrl-C "
                    "leaves it to the next start)"
                )
            worker.close()
    return 0
