"""The web console (``tuner console``): drives, scope, identification, tune and events in a
browser, over the Zenoh service, with the router's access control as the only authority.

:mod:`tuner.console.model` and :mod:`tuner.console.predict` are pure;
:mod:`tuner.console.hub` is the Zenoh side (one session per user);
:mod:`tuner.console.server` the thin HTTP + WebSocket layer; ``static/`` the pages'
scripts and the vendored plotting library (``static/vendor/VENDORED.md``).
"""
