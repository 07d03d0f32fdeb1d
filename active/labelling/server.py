"""The labelling page's web server: a Starlette app served by uvicorn on the loopback interface.

Every request must carry the random token printed in the page's URL (as Jupyter's): the ``token`` query
parameter, the ``X-Frustal-Token`` header, or the cookie the page's first request sets; without it the
answer is 403. Writing requests (POST) need the header, so another site's form cannot post with the
cookie alone. No request parameter becomes a file path: the static files are a fixed list, a sample is
an integer of the pending batch, and any query parameter outside a small set of names, or with a value
that is not plain letters, digits, ``-`` or ``_``, is refused (400) before a route runs.

Every refusal is a 4xx with a one-line JSON reason (``{"error": ...}``). Before the token, the ``Host``
header must name the address served (a page of another site, its name pointed at 127.0.0.1, is
refused); the token is compared in constant time on bytes; a body is read up to `MAX_BODY` bytes
(413 beyond) and parsed strictly (`parse_json`: bounded integers, finite floats, bounded nesting).
Every answer carries a content security policy that allows the page's own files only and no framing.

The desk (`LabelDesk`) and its run (SQLite ledger, torch networks) live in one worker thread: every
desk call goes through it in order. Committing a finished batch trains the next step there; meanwhile
the state route answers from memory ("training") and the other routes say to wait (409).
"""

from __future__ import annotations

import asyncio
import hmac
import json
import math
import re
import secrets
import threading
import traceback
from collections.abc import Callable, Collection
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from core.io import LinkRefused
from core.resources import package_file

STATIC_DIR = package_file("active", "labelling", "static")  # package data (pyproject)
STATIC_FILES = {"app.js": "text/javascript", "style.css": "text/css"}
TOKEN_COOKIE = "frustal_token"
TOKEN_HEADER = "x-frustal-token"
QUERY_NAMES = {"token", "sample", "t"}
_PLAIN = re.compile(r"^[A-Za-z0-9_-]{0,64}$")
MAX_BODY = 1_000_000
"""Bytes a request body may have (an answer is a few hundred); larger ones are refused (413) unread."""
MAX_INT_DIGITS = 15
MAX_FLOAT_CHARS = 40
MAX_DEPTH = 8
"""Nesting of arrays and objects an answer may have (it has 2)."""
SECURITY_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",  # the page's URL carries the token
    "Cross-Origin-Resource-Policy": "same-origin",
    # the page's own files only: no inline script or style, no other origin, never inside a frame
    "Content-Security-Policy": (
        "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; connect-src 'self'; "
        "base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
    ),
}


class Refused(Exception):
    """A bad request: ``status`` (4xx) and a one-line reason for the person or the client."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status


def _strict_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise ValueError(f"an integer of {len(text)} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def _strict_float(text: str) -> float:
    v = float(text) if len(text) <= MAX_FLOAT_CHARS else math.inf
    if not math.isfinite(v):
        raise ValueError(f"the number {text[:20]}{'...' if len(text) > 20 else ''} is not a finite float")
    return v


def _no_constant(text: str) -> Any:
    raise ValueError(f"{text} is not a number")


def _depth(obj: Any, limit: int) -> int:
    """Nesting depth of parsed JSON, counting no deeper than ``limit + 1``."""
    if limit < 0 or not isinstance(obj, (list, dict)):
        return 0
    items = obj.values() if isinstance(obj, dict) else obj
    return 1 + max((_depth(v, limit - 1) for v in items), default=0)


def parse_json(body: bytes) -> Any:
    """A request body as JSON, strictly: UTF-8, integers of at most `MAX_INT_DIGITS` digits, finite
    floats (no NaN, Infinity or 1e400), nesting at most `MAX_DEPTH`. Anything else is `Refused` (400)."""
    try:
        obj = json.loads(
            body.decode("utf-8"),
            parse_int=_strict_int,
            parse_float=_strict_float,
            parse_constant=_no_constant,
        )
    except json.JSONDecodeError as e:
        raise Refused(f"the answer is not JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    except UnicodeDecodeError:
        raise Refused("the answer is not JSON (not UTF-8 text)") from None
    except ValueError as e:
        raise Refused(f"the answer has a number refused: {e}") from None
    except RecursionError:
        raise Refused(f"the answer nests deeper than {MAX_DEPTH} levels") from None
    if _depth(obj, MAX_DEPTH) > MAX_DEPTH:
        raise Refused(f"the answer nests deeper than {MAX_DEPTH} levels")
    return obj


async def read_body(request: Any, limit: int) -> bytes:
    """The request's body, at most ``limit`` bytes (else `Refused` 413, read no further); a body that
    ends before its Content-Length (the client went away) is `Refused` too, not an error of the server."""
    from starlette.requests import ClientDisconnect

    declared = request.headers.get("content-length")
    if declared is not None and not (declared.isascii() and declared.isdigit() and len(declared) <= 15):
        raise Refused("Content-Length is not a number of bytes")
    if declared is not None and int(declared) > limit:
        raise Refused(f"the body has {int(declared)} bytes, more than the {limit} bytes allowed", 413)
    chunks, size = [], 0
    try:
        async for chunk in request.stream():
            size += len(chunk)
            if size > limit:
                raise Refused(f"the body has more than the {limit} bytes allowed", 413)
            chunks.append(chunk)
    except ClientDisconnect:
        raise Refused("the request ended before its body did (shorter than its Content-Length)") from None
    return b"".join(chunks)


class DeskWorker:
    """Runs every call on a desk in one thread; commits a finished batch there in the background.

    make_desk: builds the desk (called in the worker thread: SQLite connections stay in their thread).
    """

    def __init__(self, make_desk: Callable[[], Any], log: Callable[[str], None] = print) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="frustal-desk")
        self.log = log
        self.desk = self._pool.submit(make_desk).result()
        self.training = False
        self.error: str | None = None
        self.last: dict[str, Any] | None = None
        self._lock = threading.Lock()
        self.state_cache: dict[str, Any] = self._pool.submit(self.desk.state).result()
        self.maybe_complete()

    def close(self) -> None:
        """Wait for a commit in progress, close the run's ledger (in its thread), stop the thread."""
        self._pool.submit(self.desk.run.close).result()
        self._pool.shutdown(wait=True)

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(self._pool, lambda: fn(self.desk, *args))

    def maybe_complete(self) -> bool:
        """Start committing the batch (training the step) if every sample is answered."""
        with self._lock:
            if self.training or not self._pool.submit(self.desk.complete_ready).result():
                return False
            self.training = True
            self.error = None
        step = self.desk.step
        self.log(f"step {step}: the batch is answered; training on it")
        self._pool.submit(self._complete, step)
        return True

    def _complete(self, step: int) -> None:
        try:
            row = self.desk.complete()
            self.last = {"step": step, "n_labelled": row.get("n_labelled"), "accuracy": row.get("accuracy")}
            acc = row.get("accuracy")
            self.log(f"step {step} committed: {row.get('n_labelled')} labels, test accuracy {acc:.4f}")
            if self.desk.finished:
                self.log("the run has all its steps: nothing more to label (Ctrl-C ends the server)")
        except Exception as e:  # shown on the page; the answers stay saved for the next try
            self.error = (
                f"step {step} could not be committed: {e} (the answers are saved: take one back with Undo "
                "and submit it again to retry)"
            )
            self.log(self.error)
            traceback.print_exc()
        finally:
            self.state_cache = self.desk.state()
            self.training = False

    def state(self) -> dict[str, Any]:
        st = dict(self.state_cache)
        st.update({"training": self.training, "error": self.error, "last_commit": self.last})
        if self.training:
            st["training_step"] = self.desk.step
        return st


def _token_of(request: Any) -> str | None:
    return request.query_params.get("token") or request.headers.get(TOKEN_HEADER) or None


def same_token(given: str | None, token: bytes) -> bool:
    """Whether ``given`` (any text: a query, header or cookie value) is ``token``, compared in constant
    time on bytes (any character, ASCII or not, compares; none raises)."""
    if not given:
        return False
    return hmac.compare_digest(given.encode("utf-8", "replace"), token)


def served_hosts(host: str, port: int) -> tuple[str, ...]:
    """The ``Host`` header values of the address served: ``host:port`` (IPv6 in brackets), and for the
    loopback interface also ``localhost:port``."""
    shown = f"[{host}]" if ":" in host else host
    out = [f"{shown}:{port}"]
    if host in ("127.0.0.1", "::1", "localhost"):
        out += [f"localhost:{port}", f"127.0.0.1:{port}"]
    return tuple(dict.fromkeys(out))


def create_app(
    worker: DeskWorker,
    token: str,
    hosts: Collection[str] = ("127.0.0.1",),
    max_body: int = MAX_BODY,
) -> Any:
    """The Starlette app of one desk worker, guarded by ``token``; ``hosts``: the ``Host`` header values
    it answers (`served_hosts`); ``max_body``: bytes a request body may have."""
    from starlette.applications import Starlette
    from starlette.middleware import Middleware
    from starlette.middleware.base import BaseHTTPMiddleware
    from starlette.requests import Request
    from starlette.responses import FileResponse, JSONResponse, Response
    from starlette.routing import Route

    token_bytes = token.encode("utf-8")
    allowed_hosts = frozenset(h.lower() for h in hosts)

    def bad(message: str, status: int = 400) -> JSONResponse:
        return JSONResponse({"error": message}, status_code=status, headers=SECURITY_HEADERS)

    def refuse(request: Request) -> JSONResponse | None:
        """The refusal of a request before any route sees it, or None."""
        host = request.headers.get("host", "")
        if host.lower() not in allowed_hosts:
            return bad(f"Host {host[:40]!r} is not the address this page is served on", 421)
        if request.method == "POST":
            ok = same_token(request.headers.get(TOKEN_HEADER), token_bytes)
        else:
            ok = any(
                same_token(t, token_bytes) for t in (_token_of(request), request.cookies.get(TOKEN_COOKIE))
            )
        if not ok:
            return bad("open the page with the URL frustal label printed (it carries a token)", 403)
        raw_path = request.scope.get("raw_path", b"").decode("latin1")
        if ".." in raw_path or "\\" in raw_path or "//" in raw_path or "%2" in raw_path.lower():
            return bad("no such path")
        for name, value in request.query_params.multi_items():
            if name not in QUERY_NAMES or not _PLAIN.match(value):
                return bad(f"parameter {name[:20]!r} refused")
        return None

    class Guard(BaseHTTPMiddleware):
        async def dispatch(self, request: Request, call_next: Any) -> Response:
            refusal = refuse(request)
            if refusal is not None:
                return refusal
            response = await call_next(request)
            response.headers.update(SECURITY_HEADERS)
            if _token_of(request) and request.url.path == "/":
                response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict")
            return response

    async def index(request: Request) -> Response:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    async def static(request: Request) -> Response:
        name = request.path_params["name"]
        if name not in STATIC_FILES:  # a fixed list: no parameter ever reaches the file system
            return bad("no such file", 404)
        return FileResponse(STATIC_DIR / name, media_type=STATIC_FILES[name])

    async def favicon(request: Request) -> Response:
        return Response(status_code=204)  # none: the browser asks anyway

    async def state(request: Request) -> Response:
        return JSONResponse(worker.state())

    def busy() -> JSONResponse | None:
        if worker.training:
            return bad(f"training step {worker.desk.step} on the batch's answers: wait a moment", 409)
        return None

    async def item(request: Request) -> Response:
        if (b := busy()) is not None:
            return b
        try:
            return JSONResponse(await worker.call(lambda d, s: d.item(s), request.query_params.get("sample")))
        except ValueError as e:
            return bad(str(e))

    async def points(request: Request) -> Response:
        if (b := busy()) is not None:
            return b
        try:
            pts = await worker.call(
                lambda d, s: d.points(d.check_sample(s)), request.query_params.get("sample")
            )
        except ValueError as e:
            return bad(str(e))
        return Response(pts.astype("<f4").tobytes(), media_type="application/octet-stream")

    async def crop(request: Request) -> Response:
        if (b := busy()) is not None:
            return b
        try:
            png, _ = await worker.call(
                lambda d, s: d.crop_png(d.check_sample(s)), request.query_params.get("sample")
            )
        except (ValueError, FileNotFoundError) as e:
            return bad(str(e), 404 if isinstance(e, FileNotFoundError) else 400)
        return Response(png, media_type="image/png")

    async def json_object(request: Request, what: str) -> dict[str, Any] | Response:
        """A POST route's body as a JSON object, or the refusal to answer with (busy, too large, not
        JSON, not an object)."""
        if (b := busy()) is not None:
            return b
        try:
            body = parse_json(await read_body(request, max_body))
        except Refused as e:
            return bad(str(e), e.status)
        if not isinstance(body, dict):
            return bad(f"the {what} must be a JSON object")
        return body

    async def answer(request: Request) -> Response:
        body = await json_object(request, "answer")
        if isinstance(body, Response):
            return body

        def submit(d: Any) -> dict[str, Any]:
            # one trip through the worker: the answer, the new state and the next sample's view (the page
            # has fetched its points and crop meanwhile), so the next sample is drawn at once
            record = d.submit(body.get("step"), body.get("sample"), body.get("type"), body.get("box"))
            state = d.state()
            nxt = state.get("current")
            return {"saved": record, "state": state, "next": None if nxt is None else d.item(nxt)}

        try:
            out = await worker.call(submit)
        except ValueError as e:
            return bad(str(e))
        except LinkRefused as e:  # a link planted in the run folder: the answer is not saved, said so
            return bad(str(e), 409)
        worker.state_cache = out["state"]
        out["training"] = out["next"] is None and await asyncio.get_running_loop().run_in_executor(
            None, worker.maybe_complete
        )
        out["state"] = worker.state()
        return JSONResponse(out)

    async def fit(request: Request) -> Response:
        body = await json_object(request, "fit request")
        if isinstance(body, Response):
            return body
        try:
            box = await worker.call(lambda d: d.fit(body.get("sample"), body.get("box")))
        except ValueError as e:
            return bad(str(e))
        return JSONResponse({"box": box})

    async def undo(request: Request) -> Response:
        if (b := busy()) is not None:
            return b
        s = await worker.call(lambda d: d.undo())
        worker.state_cache = await worker.call(lambda d: d.state())
        if s is None:
            return bad("no answer of this batch to take back")
        return JSONResponse({"sample": s, "state": worker.state()})

    routes = [
        Route("/", index),
        Route("/static/{name}", static),
        Route("/favicon.ico", favicon),
        Route("/api/state", state),
        Route("/api/item", item),
        Route("/api/points", points),
        Route("/api/crop", crop),
        Route("/api/answer", answer, methods=["POST"]),
        Route("/api/undo", undo, methods=["POST"]),
        Route("/api/fit", fit, methods=["POST"]),
    ]

    async def not_found(request: Request, exc: Exception) -> Response:
        return bad("no such page", 404)

    async def not_allowed(request: Request, exc: Exception) -> Response:
        return bad(f"{request.method} is not allowed here", 405)

    handlers = {404: not_found, 405: not_allowed}
    app = Starlette(routes=routes, middleware=[Middleware(Guard)], exception_handlers=handlers)
    app.router.redirect_slashes = False  # a redirect would build its URL from the request's Host
    return app


def new_token() -> str:
    """48 hex digits from the operating system's random source."""
    return secrets.token_hex(24)


def serve(
    worker: DeskWorker,
    host: str = "127.0.0.1",
    port: int = 0,
    token: str | None = None,
    on_ready: Callable[[str], None] | None = None,
    max_body: int = MAX_BODY,
) -> None:
    """Serve the page until interrupted. port 0: a free one. on_ready(url) is called once bound.
    Requests must name ``host:port`` as their Host (`served_hosts`); max_body: bytes a body may have."""
    import socket

    import uvicorn

    token = token or new_token()
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise RuntimeError(f"cannot listen on {host}:{port} ({e.strerror}); try another --port") from None
    sock.listen(64)
    bound = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{bound}/?token={token}"
    app = create_app(worker, token, hosts=served_hosts(host, bound), max_body=max_body)
    config = uvicorn.Config(app, log_level="warning", access_log=False)
    server = uvicorn.Server(config)
    if on_ready is not None:
        on_ready(url)
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
