"""Sub-commands of the ``tuner`` CLI.

Every module here that defines ``register(subparsers, group)`` is picked up by
:mod:`tuner.cli`. ``group`` is ``"top"`` for top-level commands (``tuner scan``) and
``"design"`` for ``tuner design <method>``; a module returns without adding anything
for a group it does not serve. A command's handler is ``args.func(args) -> int``.
"""
