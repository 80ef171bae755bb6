"""``tuner console``: the web console's HTTP + WebSocket server (aiohttp).

Why aiohttp (and not Starlette + uvicorn): one package gives the HTTP server, the
WebSocket server and the asyncio runner; the console needs nothing an ASGI stack adds
(no ASGI middleware, no second server process model), and the Zenoh callbacks hand
their updates to one asyncio loop (``call_soon_threadsafe``) that aiohttp runs. Two
packages (Starlette, uvicorn) plus their WebSocket backend would do the same with more
moving parts.

The layer is thin: pages are static HTML + small scripts (``static/``); every figure
they show comes from the pure :mod:`tuner.console.model` and
:mod:`tuner.console.predict` through a :class:`tuner.console.hub.Hub`, one per logged-in
user, whose Zenoh session carries *that user's* credentials -- the router's access
control decides what the user may read and do. The console keeps no password: the
login form's password goes into the session's config and is dropped once the session
is open. The session cookie is HttpOnly and SameSite=Strict. Where the router asks no
credentials, the console opens one session without any and needs no login.

Every bad input is answered with a JSON ``{"error": ...}`` naming the value (400), a
refusal of the router or the service with 403 / 502; the server keeps running.
"""
from __future__ import annotations

import asyncio
import json
import logging
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Awaitable, Callable

from aiohttp import WSMsgType, web

from protocol.errors import ConfigError, ServotwinError
from protocol.keys import parse_drive_id
from protocol.schemas import SchemaError
from tuner.console.hub import Hub, Refused
from tuner.console.model import csv_window, frf_plot, pole_zero, response_plot
from tuner.console.pages import PAGES, page_html, login_html
from tuner.service.zconfig import ZenohSettings

log = logging.getLogger("tuner.console")
STATIC = Path(__file__).with_name("static")
COOKIE = "servotwin_console"
MAX_LOGINS = 64
ANON_RETRY_S = 30.0


@dataclass
class ConsoleConfig:
    """Where the console listens and which router it uses."""

    host: str = "127.0.0.1"
    port: int = 8765
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    zenoh_config: str | None = None

    def settings(self, user: str | None = None, password: str | None = None
                 ) -> ZenohSettings:
        return ZenohSettings(mode="client", connect=self.connect, listen=(),
                             config_file=self.zenoh_config, user=user, password=password)


def parse_http(text: str) -> tuple[str, int]:
    """``HOST:PORT`` of ``--http`` (pure)."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError(f"--http (={text!r}) must be HOST:PORT with a port in "
                          "[0, 65535], e.g. 127.0.0.1:8765")
    return host.strip("[]"), int(port)


@dataclass
class Console:
    """The server's state: the anonymous hub (router without credentials) or the hubs
    of the logged-in users, by session token."""

    config: ConsoleConfig
    anonymous: Hub | None = None
    anonymous_error: str | None = None
    logins: dict[str, Hub] = field(default_factory=dict)
    _anon_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    _anon_retry_at: float = 0.0

    async def run_blocking(self, fn: Callable[..., Any], *a: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(None, fn, *a)

    async def try_anonymous(self) -> Hub | None:
        """A session without credentials, once it succeeded (the router asks none). A
        refusal is remembered for ``ANON_RETRY_S`` (a router with access control: the
        login form is shown at once, not after another refused session)."""
        async with self._anon_lock:
            loop = asyncio.get_running_loop()
            if self.anonymous is None and loop.time() >= self._anon_retry_at:
                try:
                    self.anonymous = await self.run_blocking(Hub.open,
                                                             self.config.settings(), loop)
                    self.anonymous_error = None
                except Refused as err:
                    self.anonymous_error = str(err)
                    self._anon_retry_at = loop.time() + ANON_RETRY_S
            return self.anonymous

    async def hub_of(self, request: web.Request) -> Hub | None:
        tok = request.cookies.get(COOKIE)
        if tok and tok in self.logins:
            return self.logins[tok]
        if self.anonymous is not None:
            return self.anonymous
        return None

    async def close(self) -> None:
        hubs = list(self.logins.values()) + ([self.anonymous] if self.anonymous else [])
        self.logins.clear()
        self.anonymous = None
        for h in hubs:
            await self.run_blocking(h.close)


def _json(data: Any, status: int = 200) -> web.Response:
    from protocol.schemas import jsonable

    return web.json_response(jsonable(data), status=status,
                             dumps=lambda d: json.dumps(d, allow_nan=False))


def _error(message: str, status: int = 400, field_name: str | None = None) -> web.Response:
    return _json({"error": message, "field": field_name}, status)


@web.middleware
async def errors(request: web.Request, handler: Callable[[web.Request],
                                                          Awaitable[web.StreamResponse]]
                 ) -> web.StreamResponse:
    """Bad input -> 400 with one line; refusals -> 403/502; anything else -> 500. The
    console keeps running."""
    try:
        return await handler(request)
    except web.HTTPException:
        raise
    except SchemaError as err:
        return _error(str(err), 400, err.field)
    except Refused as err:
        status = 403 if "access control" in str(err) else 502
        return _error(str(err), status, getattr(err, "field", None))
    except (ConfigError, ValueError) as err:
        return _error(str(err), 400)
    except ServotwinError as err:
        return _error(str(err), 502)
    except Exception as err:  # noqa: BLE001 - an answer, never a dead console
        log.exception("request %s failed", request.path)
        return _error(f"{type(err).__name__}: {err}", 500)


def build_app(config: ConsoleConfig) -> web.Application:
    console = Console(config)
    app = web.Application(middlewares=[errors], client_max_size=256 * 1024)
    app["console"] = console

    async def need_hub(request: web.Request) -> Hub:
        hub = await console.hub_of(request)
        if hub is None:
            hub = await console.try_anonymous()
        if hub is None:
            raise web.HTTPUnauthorized(text=json.dumps(
                {"error": "log in first (the router asks for credentials)"}),
                content_type="application/json")
        return hub

    def drive_of(request: web.Request) -> str:
        d = request.match_info["drive"]
        parse_drive_id(d)
        return d

    async def index(request: web.Request) -> web.StreamResponse:
        if await console.hub_of(request) or await console.try_anonymous():
            raise web.HTTPFound("/drives")
        raise web.HTTPFound("/login")

    async def login_form(request: web.Request) -> web.StreamResponse:
        if await console.hub_of(request) or await console.try_anonymous():
            raise web.HTTPFound("/drives")
        return web.Response(text=login_html(None, config.connect), content_type="text/html")

    async def login(request: web.Request) -> web.StreamResponse:
        form = await request.post()
        user = str(form.get("user", "")).strip()
        password = str(form.get("password", ""))
        if not user or not password:
            return web.Response(text=login_html("user and password are both required",
                                                config.connect),
                                content_type="text/html", status=400)
        if len(console.logins) >= MAX_LOGINS:
            return web.Response(text=login_html(f"at most {MAX_LOGINS} sessions at once: "
                                                "log out elsewhere", config.connect),
                                content_type="text/html", status=503)
        settings = config.settings(user, password)
        del password                                 # only the session's config has it
        try:
            hub = await console.run_blocking(Hub.open, settings, asyncio.get_running_loop())
        except Refused as err:
            return web.Response(text=login_html(f"login refused: {err}", config.connect),
                                content_type="text/html", status=403)
        finally:
            del settings
        tok = secrets.token_urlsafe(32)
        console.logins[tok] = hub
        resp = web.HTTPFound("/drives")
        resp.set_cookie(COOKIE, tok, httponly=True, samesite="Strict", path="/")
        raise resp

    async def logout(request: web.Request) -> web.StreamResponse:
        tok = request.cookies.get(COOKIE)
        hub = console.logins.pop(tok, None) if tok else None
        if hub is not None:
            await console.run_blocking(hub.close)
        resp = web.HTTPFound("/login")
        resp.del_cookie(COOKIE, path="/")
        raise resp

    def page(name: str) -> Callable[[web.Request], Awaitable[web.StreamResponse]]:
        async def handler(request: web.Request) -> web.StreamResponse:
            hub = await console.hub_of(request) or await console.try_anonymous()
            if hub is None:
                raise web.HTTPFound("/login")
            drive = request.match_info.get("drive")
            if drive is not None:
                parse_drive_id(drive)
            return web.Response(text=page_html(name, drive, hub.user,
                                               logged_in=hub is not console.anonymous),
                                content_type="text/html")
        return handler

    async def api_drives(request: web.Request) -> web.StreamResponse:
        hub = await need_hub(request)
        return _json({"user": hub.user, "drives": hub.drive_rows()})

    async def api_csv(request: web.Request) -> web.StreamResponse:
        hub = await need_hub(request)
        drive = drive_of(request)

        def num(name: str) -> float | None:
            v = request.query.get(name)
            if v is None or v == "":
                return None
            try:
                return float(v)
            except ValueError as err:
                raise ConfigError(f"{name} (={v!r}) must be a time in seconds") from err

        text = csv_window(hub.scope_columns(drive), num("t0"), num("t1"))
        return web.Response(text=text, content_type="text/csv", headers={
            "Content-Disposition": f'attachment; filename="{drive}-scope.csv"'})

    async def api_params(request: web.Request) -> web.StreamResponse:
        hub = await need_hub(request)
        return _json(await console.run_blocking(hub.params, drive_of(request)))

    async def api_probe(request: web.Request) -> web.StreamResponse:
        hub = await need_hub(request)
        drive = drive_of(request)
        return _json({"drive": drive, "may": await console.run_blocking(hub.probe, drive)})

    async def body_of(request: web.Request) -> dict[str, Any]:
        try:
            d = await request.json()
        except (ValueError, UnicodeDecodeError) as err:
            raise ConfigError(f"the request body must be JSON: {err}") from err
        if not isinstance(d, dict):
            raise ConfigError("the request body must be a JSON object")
        return d

    async def api_tune(request: web.Request) -> web.StreamResponse:
        hub = await need_hub(request)
        drive = drive_of(request)
        body = await body_of(request)
        return _json(await console.run_blocking(hub.start_tune, drive, body))

    async def api_ident(request: web.Request) -> web.StreamResponse:
        hub = await need_hub(request)
        drive = drive_of(request)
        rec = await console.run_blocking(hub.identification, drive)
        ident, moves = rec.get("identification"), rec.get("moves")
        out: dict[str, Any] = {"drive": drive, "identification": None,
                               "moves": None if not moves else {
                                   "job": moves.get("job"), "status": moves.get("status"),
                                   "after": measured_response(moves.get("after")),
                                   "before": measured_response(moves.get("before")),
                                   "predicted_after": moves.get("predicted_after"),
                                   "checks": moves.get("checks")}}
        if ident:
            fit = ident.get("fit") or {}
            out["identification"] = {
                "job": ident.get("job"), "time": ident.get("time"),
                "frf": frf_plot(ident), "pole_zero": pole_zero(ident),
                "model": ident.get("model"), "fit_error": fit.get("fit_error"),
                "resonances_hz": fit.get("resonances_hz"),
                "antiresonances_hz": fit.get("antiresonances_hz"),
                "method": ident.get("method"), "n_averages": ident.get("n_averages")}
        return _json(out)

    async def api_predict(request: web.Request) -> web.StreamResponse:
        from tuner.console.predict import predict_request

        hub = await need_hub(request)
        drive = drive_of(request)
        body = await body_of(request)
        params = await console.run_blocking(hub.params, drive)
        ident = None
        if body.get("model") == "identify":
            try:
                ident = (await console.run_blocking(hub.identification, drive)
                         ).get("identification")
            except Refused:
                ident = None
        return _json(await console.run_blocking(predict_request, params, body, ident))

    async def api_job(request: web.Request) -> web.StreamResponse:
        hub = await need_hub(request)
        drive = drive_of(request)
        with hub.lock:
            rec = hub.jobs.get(drive)
        return _json({"drive": drive, "job": rec})

    async def ws(request: web.Request) -> web.StreamResponse:
        hub = await need_hub(request)
        sock = web.WebSocketResponse(heartbeat=20.0, max_msg_size=64 * 1024)
        await sock.prepare(request)
        from tuner.console.hub import Client

        client = Client(asyncio.Queue(maxsize=4096))
        hub.clients.add(client)
        await sock.send_json(hub.snapshot())
        await sock.send_json({"type": "drives", "rows": hub.drive_rows()})

        async def pump() -> None:
            while True:
                msg = await client.queue.get()
                await sock.send_str(json.dumps(msg, allow_nan=False, default=str))

        task = asyncio.create_task(pump())
        try:
            async for m in sock:
                if m.type != WSMsgType.TEXT:
                    continue
                try:
                    d = json.loads(m.data)
                    if "scope" in d:
                        scope = d["scope"]
                        if scope is not None:
                            parse_drive_id(scope)
                        client.scope = scope
                except (ValueError, ConfigError, TypeError) as err:
                    await sock.send_json({"type": "error", "error": str(err)})
        finally:
            task.cancel()
            hub.clients.discard(client)
        return sock

    r = app.router
    r.add_get("/", index)
    r.add_get("/login", login_form)
    r.add_post("/login", login)
    r.add_post("/logout", logout)
    for name, spec in PAGES.items():
        r.add_get(spec["path"], page(name))
    r.add_get("/api/drives", api_drives)
    r.add_get("/api/drives/{drive}/params", api_params)
    r.add_get("/api/drives/{drive}/probe", api_probe)
    r.add_get("/api/drives/{drive}/scope.csv", api_csv)
    r.add_get("/api/drives/{drive}/identification", api_ident)
    r.add_get("/api/drives/{drive}/job", api_job)
    r.add_post("/api/drives/{drive}/predict", api_predict)
    r.add_post("/api/drives/{drive}/tune", api_tune)
    r.add_get("/ws", ws)
    r.add_static("/static", STATIC, follow_symlinks=False)

    async def on_cleanup(app: web.Application) -> None:
        await console.close()

    app.on_cleanup.append(on_cleanup)
    return app


def measured_response(move: Any) -> dict[str, Any] | None:
    """A verification move of the ``ident`` reply (``t``, ``r``, ``y``, ``predicted``) for
    the plot (pure)."""
    if not isinstance(move, dict) or not move.get("t"):
        return None
    return response_plot(move["t"], {k: move[k] for k in ("r", "y", "predicted")
                                     if k in move})


async def serve(config: ConsoleConfig, ready: Callable[[dict[str, Any]], None],
                stop: asyncio.Event) -> None:
    app = build_app(config)
    runner = web.AppRunner(app, access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, config.host, config.port)
    try:
        await site.start()
    except OSError as err:
        await runner.cleanup()
        raise ConfigError(f"--http {config.host}:{config.port} cannot be opened: "
                          f"{err.strerror}") from err
    port = runner.addresses[0][1] if runner.addresses else config.port
    t0 = time.time()
    ready({"event": "ready", "http": f"http://{config.host}:{port}",
           "connect": list(config.connect), "started": t0})
    try:
        await stop.wait()
    finally:
        await runner.cleanup()
