"""The console's pages: plain HTML shells; the page scripts in ``static/`` fill them from
the WebSocket and the JSON API. Pure (strings in, strings out)."""
from __future__ import annotations

import html
from typing import Any, Sequence

#: page name -> route, title, script, whether it is about one drive
PAGES: dict[str, dict[str, Any]] = {
    "drives": {"path": "/drives", "title": "Drives", "script": "drives.js", "drive": False},
    "scope": {"path": "/scope/{drive}", "title": "Scope", "script": "scope.js",
              "drive": True},
    "ident": {"path": "/ident/{drive}", "title": "Identification", "script": "ident.js",
              "drive": True},
    "tune": {"path": "/tune/{drive}", "title": "Tune", "script": "tune.js", "drive": True},
    "events": {"path": "/events", "title": "Events", "script": "events.js", "drive": False},
}

_HEAD = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<link rel="icon" href="data:,">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title} - servotwin console</title>
<link rel="stylesheet" href="/static/vendor/uPlot.min.css">
<link rel="stylesheet" href="/static/console.css">
</head>"""


def _nav(active: str, drive: str | None, user: str | None, logged_in: bool) -> str:
    links = []
    for name, spec in PAGES.items():
        if spec["drive"]:
            if drive is None:
                continue
            href = spec["path"].replace("{drive}", drive)
        else:
            href = spec["path"]
        cls = ' class="active"' if name == active else ""
        links.append(f'<a href="{html.escape(href)}"{cls}>{spec["title"]}</a>')
    who = html.escape(user) if user else "no login (open router)"
    out = ('<form method="post" action="/logout"><button id="logout" type="submit">'
           'Log out</button></form>') if logged_in else ""
    d = f'<span class="drive-tag">{html.escape(drive)}</span>' if drive else ""
    return (f'<header><span class="brand">servotwin</span>{d}<nav>{"".join(links)}</nav>'
            f'<span class="user">user <b id="user">{who}</b> '
            f'<span id="conn" class="conn">connecting</span></span>{out}</header>')


def page_html(name: str, drive: str | None, user: str | None, logged_in: bool) -> str:
    spec = PAGES[name]
    title = spec["title"] + (f" {drive}" if drive else "")
    data = html.escape(drive or "")
    return (_HEAD.format(title=html.escape(title))
            + f'<body data-page="{name}" data-drive="{data}">'
            + _nav(name, drive, user, logged_in)
            + '<main id="main"></main>'
            + '<script src="/static/vendor/uPlot.iife.min.js"></script>'
            + '<script src="/static/console.js"></script>'
            + f'<script src="/static/{spec["script"]}"></script></body></html>')


def login_html(error: str | None, connect: Sequence[str]) -> str:
    err = f'<p class="error" id="login-error">{html.escape(error)}</p>' if error else ""
    router = html.escape(", ".join(connect))
    return (_HEAD.format(title="Log in")
            + '<body data-page="login"><header><span class="brand">servotwin</span>'
            + '<nav></nav></header><main><section class="login card">'
            + f'<h1>Log in</h1><p class="hint">Zenoh router {router}: your Zenoh user '
            + 'decides what you may do (monitor: watch; operator: tune).</p>' + err
            + '<form method="post" action="/login">'
            + '<label>user <input name="user" id="user-input" autocomplete="username" '
            + 'required></label>'
            + '<label>password <input name="password" id="password-input" type="password" '
            + 'autocomplete="current-password" required></label>'
            + '<button type="submit" id="login-button">Log in</button></form>'
            + '</section></main></body></html>')
