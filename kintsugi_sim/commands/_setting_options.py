"""typer options whose default and help come from a settings dataclass field, so each is written once.

A settings dataclass (e.g. :class:`kintsugi_stats.downstream.config.RecordingSettings`) declares each field's
default and, in its metadata, its ``help``; a command declares ``attempts: int = setting_option(RecordingSettings,
"attempts")`` and shows the same default and text as the campaign's config and the defaults table of
``docs/method.md``.
"""

from __future__ import annotations

from dataclasses import MISSING, fields

import typer

from kintsugi_sim.commands._cli_errors import fail

__all__ = ["checked_settings", "setting_default", "setting_help", "setting_option"]


def _field(settings: type, name: str):
    for item in fields(settings):
        if item.name == name:
            return item
    raise KeyError(f"{settings.__name__} has no setting {name!r}")


def setting_default(settings: type, name: str):
    """The default of one field of a settings dataclass (its factory called for mutable defaults)."""
    item = _field(settings, name)
    if item.default is not MISSING:
        return item.default
    if item.default_factory is not MISSING:
        return item.default_factory()
    raise ValueError(f"{settings.__name__}.{name} has no default")


def setting_help(settings: type, name: str) -> str:
    """The ``help`` text a settings dataclass gives one field (in its metadata)."""
    text = _field(settings, name).metadata.get("help")
    if not text:
        raise ValueError(f"{settings.__name__}.{name} has no help text in its field metadata")
    return text


def setting_option(settings: type, name: str, *flags: str, **option):
    """A ``typer.Option`` for one field: its default and help from the dataclass, ``flags``/``option`` passed on."""
    return typer.Option(setting_default(settings, name), *flags, help=setting_help(settings, name), **option)


def checked_settings(settings: type, flags: dict[str, str] | None = None, prefix: str | None = None, **values):
    """``settings(**values)``, its own checks turned into a one-line CLI error that names the flags.

    The dataclass checks each value once (for the library, the campaign and the CLI alike); its message
    names a field as ``<prefix>.<field>`` (``prefix`` defaults to the class name), which is rewritten here to
    the option's flag: ``--<field with dashes>``, or ``flags[field]`` where the option is spelled otherwise
    (``num_envs`` is ``--envs``).
    """
    try:
        return settings(**values)
    except ValueError as err:
        message = str(err)
        owner = prefix or settings.__name__
        # longest names first: "Cls.eval_seed" must not rewrite the head of "Cls.eval_seed_a"
        for name in sorted(values, key=len, reverse=True):
            flag = (flags or {}).get(name, "--" + name.replace("_", "-"))
            message = message.replace(f"{owner}.{name}", flag)
        fail(message)
