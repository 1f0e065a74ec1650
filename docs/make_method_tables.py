"""Write the generated blocks of ``docs/method.md``: the table reference (§3) from the schemas in
:mod:`kintsugi_stats.tables`, and the campaign defaults (§8) from :class:`kintsugi_stats.downstream.DownstreamConfig`.

Run: ``python docs/make_method_tables.py`` (rewrites the blocks between the ``tables:begin`` /
``tables:end`` and ``defaults:begin`` / ``defaults:end`` markers in place); ``--check`` exits 1 when a
block is out of date.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

from kintsugi_stats.downstream.config import FILE_KEYS, GROUPS, DownstreamConfig
from kintsugi_stats.tables import SPECS, TableSpec

METHOD = Path(__file__).resolve().parent / "method.md"
BEGIN, END = "<!-- tables:begin -->", "<!-- tables:end -->"
DEFAULTS_BEGIN, DEFAULTS_END = "<!-- defaults:begin -->", "<!-- defaults:end -->"


def _column(name: str, spec) -> str:
    notes = [spec.kind]
    if spec.ge is not None and spec.le is not None:
        notes.append(f"{spec.ge:g}–{spec.le:g}")
    elif spec.ge is not None:
        notes.append(f"≥ {spec.ge:g}")
    elif spec.le is not None:
        notes.append(f"≤ {spec.le:g}")
    if spec.isin is not None:
        notes.append("one of " + " / ".join(repr(v) if v == "" else str(v) for v in spec.isin))
    if spec.nullable:
        notes.append("nullable")
    if not spec.required:
        notes.append("optional")
    return f"`{name}` ({', '.join(notes)})"


def table_markdown(spec: TableSpec) -> str:
    """One table's entry: name, description, columns with kinds and checks, uniqueness and row checks."""
    lines = [f"- **{spec.name}** — {spec.description}.", "  Columns: " + "; ".join(
        _column(name, column) for name, column in spec.columns.items()) + "."]
    if spec.key:
        lines.append(f"  Key: ({', '.join(spec.key)}).")
    extra = [f"({', '.join(u)})" for u in spec.unique if u != spec.key]
    if extra:
        lines.append("  Unique: " + ", ".join(extra) + ".")
    for group in spec.one_of:
        lines.append(f"  At least one of: {', '.join(group)}.")
    if spec.row_checks:
        lines.append("  Row checks: " + "; ".join(check.name for check in spec.row_checks) + ".")
    return "\n".join(lines)


def reference_block() -> str:
    """The generated table reference, markers included."""
    return "\n".join([BEGIN, *(table_markdown(spec) for spec in SPECS.values()), END])


def defaults_block() -> str:
    """The generated campaign-defaults table, markers included: one row per setting of a campaign file."""
    config = DownstreamConfig()
    file_key = {target: key for key, target in FILE_KEYS.items()}
    rows = ["| campaign file key | attribute | default | meaning |", "|---|---|---|---|"]
    values = config.to_dict()
    for item in fields(DownstreamConfig):
        if item.name in GROUPS:
            settings = [(item.name, setting) for setting in fields(GROUPS[item.name])]
        else:
            settings = [(None, item)]
        for group, setting in settings:
            key = file_key[(group, setting.name)] if group else setting.name
            attribute = f"{group}.{setting.name}" if group else setting.name
            default = json.dumps(values[key], ensure_ascii=False)
            meaning = setting.metadata["help"].replace("|", r"\|")
            rows.append(f"| `{key}` | `{attribute}` | `{default}` | {meaning} |")
    return "\n".join([DEFAULTS_BEGIN, *rows, DEFAULTS_END])


def _replace_block(text: str, begin: str, end: str, block: str) -> str:
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"{METHOD} must hold one {begin} ... {end} block")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + block + tail


def updated_text(text: str) -> str:
    """``text`` (the method document) with its generated blocks replaced by the current ones."""
    text = _replace_block(text, BEGIN, END, reference_block())
    return _replace_block(text, DEFAULTS_BEGIN, DEFAULTS_END, defaults_block())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="Only report whether the block is current.")
    args = parser.parse_args()
    text = METHOD.read_text(encoding="utf-8")
    new = updated_text(text)
    if args.check:
        if new != text:
            print(f"{METHOD}: a generated block is out of date; run python docs/make_method_tables.py")
            return 1
        return 0
    METHOD.write_text(new, encoding="utf-8")
    print(f"wrote the table reference ({len(SPECS)} tables) and the campaign defaults of {METHOD}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
