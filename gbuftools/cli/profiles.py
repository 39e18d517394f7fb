"""``gbuf profiles``: list the known profiles, show one, or list the decode-op vocabulary."""

from __future__ import annotations

import click

from gbuftools.cli import _render
from gbuftools.cli._options import json_option, resolve_profile


@click.group("profiles", invoke_without_command=True)
@json_option
@click.pass_context
def command(ctx: click.Context, as_json: bool) -> None:
    """The built-in and installed profiles and what each decodes."""
    if ctx.invoked_subcommand is not None:
        return
    from gbuftools.channels import CHANNELS
    from gbuftools.profiles import discover

    entries = discover()
    if as_json:
        _render.emit_json([{"id": e.id, "path": str(e.path), "origin": e.origin, "error": e.error,
                            "engine": e.profile.engine if e.profile else None,
                            "confidence": e.profile.confidence if e.profile else None,
                            "channels": {n: e.profile.recovery(n)[0] for n in CHANNELS} if e.profile else {},
                            "image": {"files": list(e.profile.image.files), "encoding": e.profile.image.encoding}
                            if e.profile and e.profile.image else None}
                           for e in entries])
    else:
        _render.profiles(entries)


@command.command("show")
@click.argument("name")
@click.option("--option", "options", multiple=True, metavar="KEY=VALUE", help="Profile option.")
def show(name: str, options: tuple[str, ...]) -> None:
    """Targets, channels, options and sources of one profile."""
    _render.profile(resolve_profile(name, options))


@command.command("ops")
@json_option
def ops(as_json: bool) -> None:
    """The closed vocabulary of decode ops."""
    from gbuftools.profiles import describe_ops
    if as_json:
        _render.emit_json(describe_ops())
    else:
        _render.ops(describe_ops())
