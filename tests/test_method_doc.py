"""docs/method.md: the section numbers code cites exist, and §3 agrees with the table schemas."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

from kintsugi_stats.tables import SPECS

REPO = Path(__file__).resolve().parents[1]
METHOD = REPO / "docs" / "method.md"


def _generator():
    spec = importlib.util.spec_from_file_location("make_method_tables", REPO / "docs" / "make_method_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sections_one_to_eight_in_order():
    headings = re.findall(r"^## (\d+)\. ", METHOD.read_text(encoding="utf-8"), flags=re.M)
    assert headings == [str(i) for i in range(1, 9)]


def test_every_cited_section_exists():
    text = METHOD.read_text(encoding="utf-8")
    sections = set(re.findall(r"^## (\d+)\. ", text, flags=re.M))
    cited = set()
    for path in [*REPO.glob("kintsugi_stats/**/*.py"), *REPO.glob("kintsugi_sim/**/*.py"),
                 *REPO.glob("analyses/*.py"), *REPO.glob("tests/*.py")]:
        cited |= set(re.findall(r"(?:DESIGN|method)\.md §(\d+)", path.read_text(encoding="utf-8")))
    assert cited and cited <= sections, sorted(cited - sections)


def test_table_reference_is_current_and_names_every_column():
    text = METHOD.read_text(encoding="utf-8")
    generator = _generator()
    assert generator.updated_text(text) == text, "run: python docs/make_method_tables.py"
    block = text[text.index(generator.BEGIN):text.index(generator.END)]
    for name, spec in SPECS.items():
        entry = block[block.index(f"**{name}**"):]
        entry = entry[:entry.find("\n- **")] if "\n- **" in entry else entry
        for column in spec.columns:
            assert f"`{column}`" in entry, (name, column)
