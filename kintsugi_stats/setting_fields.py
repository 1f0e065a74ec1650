"""Dataclass fields that carry their own help text, so a setting's default and meaning are written once.

A settings dataclass declares ``attempts: int = setting(1, "Attempts per start.")``; the CLI builds its
option from the field (``kintsugi_sim.commands._setting_options.setting_option``) and the docs' defaults
table reads the same ``help`` (``docs/make_method_tables.py``).
"""

from __future__ import annotations

from dataclasses import field

__all__ = ["setting"]


def setting(default, meaning: str, *, factory: bool = False):
    """A dataclass field with ``default`` (or, with ``factory=True``, ``default()`` per instance) and ``help``.

    Parameters
    ----------
    default : object or callable
        The default value; a zero-argument callable when ``factory`` is true (for mutable defaults).
    meaning : str
        What the setting does, units included: the CLI's and the docs' help text.
    """
    if not meaning:
        raise ValueError("a setting needs its meaning (the help text)")
    if factory:
        return field(default_factory=default, metadata={"help": meaning})
    return field(default=default, metadata={"help": meaning})
