"""Write the table reference of ``docs/method.md`` §3 from the schemas in :mod:`kintsugi_stats.tables`.

Run: ``python docs/make_method_tables.py`` (rewrites the block between the ``tables:begin`` and
``tables:end`` markers in place); ``--check`` exits 1 when the block is out of date.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kintsugi_stats.tables import SPECS, TableSpec

METHOD = Path(__file__).resolve().parent / "method.md"
BEGIN, END = "<!-- tables:begin -->", "<!-- tables:end -->"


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
    """The generated block, markers included."""
    return "\n".join([BEGIN, *(table_markdown(spec) for spec in SPECS.values()), END])


def updated_text(text: str) -> str:
    """``text`` (the method document) with its table block replaced by :func:`reference_block`."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"{METHOD} must hold one {BEGIN} ... {END} block")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return head + reference_block() + tail


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="Only report whether the block is current.")
    args = parser.parse_args()
    text = METHOD.read_text(encoding="utf-8")
    new = updated_text(text)
    if args.check:
        if new != text:
            print(f"{METHOD}: table reference is out of date; run python docs/make_method_tables.py")
            return 1
        return 0
    METHOD.write_text(new, encoding="utf-8")
    print(f"wrote the table reference of {METHOD} ({len(SPECS)} tables)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
