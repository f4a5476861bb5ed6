"""One noun of `nsl NOUN VERB` per module: each defines `register(app)`, which adds exactly one Typer
group to the root app (checked by `nsl_cli.main`).

Modules import their stage packages inside the command functions, so `nsl --help` stays fast
and a device that installed only some stages still gets a working `nsl`.
"""
