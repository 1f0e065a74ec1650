"""``kintsugi report build``: the builder's mechanics on toy notebooks, then the real analyses/ on fixture data."""

from __future__ import annotations

import hashlib
import html
import re
import subprocess
import sys
import textwrap
from importlib.metadata import version as dist_version
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.stats.proportion import proportion_confint
from typer.testing import CliRunner

from kintsugi_sim.cli import app
from kintsugi_stats.cache_dirs import mark_cache_dir
from kintsugi_stats.reporting import (
    DATA_DIR_ENV,
    GENERATOR_MARK,
    NotebookSpecError,
    ReportBuildError,
    build_reports,
    discover_notebooks,
    hash_data_files,
    load_notebook_spec,
)
from kintsugi_stats.reporting.mathml import MathRenderError, markdown_math_to_mathml

from fixtures_report import write_fixture_data

REPO = Path(__file__).resolve().parents[1]
FIGURE = re.compile(r'<img [^>]*src="data:image/png;base64,')  # an embedded figure (the CSS has data URIs too)
ANALYSES = REPO / "analyses"

TOY_TABLE_NB = '''\
# %% [markdown]
# # Toy table page
#
# Does the toy table load?

# %%
REQUIRES = ["toy.parquet"]
import os, sys
from pathlib import Path
import pandas as pd
import matplotlib.pyplot as plt
DATA_DIR = Path(os.environ["KINTSUGI_DATA_DIR"])
toy = pd.read_parquet(DATA_DIR / "toy.parquet")
print("kernel environment:", sys.prefix)
print("rows seen:", len(toy))

# %% [markdown]
# ## Toy heading
#
# The estimate $\\hat p_{\\mathrm{rec}} < \\tau$ and, in code, `$HOME` stays as typed.

# %%
fig, ax = plt.subplots()
ax.plot(toy["x"], toy["y"])
plt.show()
'''

TOY_SKIPPED_NB = '''\
# %% [markdown]
# # Needs a missing table
#
# Is the audit table there?

# %%
REQUIRES = ["teacher_audit.parquet"]
raise AssertionError("a skipped notebook must never run")
'''

TOY_FAILING_NB = '''\
# %% [markdown]
# # Breaks in its second code cell
#
# Does a failure name the cell?

# %%
REQUIRES = []
x = 1

# %%
y = x + 1
raise ValueError("column 'success' has NaN in rows [3]")
'''


def _write(folder: Path, name: str, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


def _toy_folders(root: Path) -> tuple[Path, Path, Path]:
    analyses = root / "analyses"
    _write(analyses, "01_table.py", TOY_TABLE_NB)
    _write(analyses, "02_skipped.py", TOY_SKIPPED_NB)
    data = root / "data"
    data.mkdir()
    pd.DataFrame({"x": [0.0, 1.0, 2.0], "y": [1.0, 3.0, 2.0]}).to_parquet(data / "toy.parquet")
    return analyses, data, root / "out"


@pytest.fixture()
def toy(tmp_path):
    return _toy_folders(tmp_path)


@pytest.fixture(scope="module")
def toy_built(tmp_path_factory):
    """The toy folders built once through the console script, with a bare PATH and no kernelspec.

    This is the README's main-job situation: the builder must pin its own interpreter as the kernel
    rather than rely on an activated venv or a registered ``python3`` kernel.
    """
    root = tmp_path_factory.mktemp("toy")
    analyses, data, out = _toy_folders(root)
    script = Path(sys.executable).with_name("kintsugi")
    env = {"PATH": "/usr/bin:/bin", "HOME": str(root), "JUPYTER_PATH": str(root / "nokernels")}
    proc = subprocess.run(
        [str(script), "report", "build", "--data", str(data), "--out", str(out), "--analyses", str(analyses)],
        env=env, capture_output=True, text=True, timeout=600,  # generous: a loaded 2-core machine
    )
    assert proc.returncode == 0, proc.stderr
    return analyses, data, out, proc.stdout + proc.stderr


# ---------------------------------------------------------------------------------------------------
# Builder mechanics (toy notebooks, no statistics involved)
# ---------------------------------------------------------------------------------------------------


def test_spec_reads_title_question_and_requires(toy):
    analyses, _, _ = toy
    spec = load_notebook_spec(analyses / "01_table.py")
    assert spec.title == "Toy table page"
    assert spec.question == "Does the toy table load?"
    assert spec.requires == ("toy.parquet",)
    assert [s.name for s in discover_notebooks(analyses)] == ["01_table", "02_skipped"]


def test_spec_without_requires_is_rejected_by_name(tmp_path):
    path = _write(tmp_path, "01_bad.py", "# %% [markdown]\n# # T\n\n# %%\nx = 1\n")
    with pytest.raises(NotebookSpecError, match=r"01_bad\.py.*REQUIRES"):
        load_notebook_spec(path)
    path = _write(tmp_path, "02_bad.py", "# %% [markdown]\n# # T\n\n# %%\nREQUIRES = ['../x.parquet']\n")
    with pytest.raises(NotebookSpecError, match=r"relative to the data folder"):
        load_notebook_spec(path)


def test_hashes_match_hashlib(toy):
    _, data, _ = toy
    (files,) = hash_data_files(data)
    # independent value: hashlib over the file's bytes
    assert files.sha256 == hashlib.sha256((data / "toy.parquet").read_bytes()).hexdigest()
    assert files.rows == 3 and files.relative_path == "toy.parquet"


def test_provenance_leaves_out_hidden_files_and_tagged_cache_folders(tmp_path):
    """A folder tagged per the Cache Directory Tagging Specification (https://bford.info/cachedir/) is
    scratch: it and everything under it are left out; a tag without the signature marks nothing."""
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "table.csv").write_text("a\n1\n")
    (tmp_path / ".hidden").write_text("x")
    mark_cache_dir(tmp_path / "kept" / "work", "test scratch")
    (tmp_path / "kept" / "work" / "big.bin").write_bytes(b"0" * 10)
    (tmp_path / "kept" / "work" / "deeper").mkdir()
    (tmp_path / "kept" / "work" / "deeper" / "more.bin").write_bytes(b"1")
    (tmp_path / "fake").mkdir()
    (tmp_path / "fake" / "CACHEDIR.TAG").write_text("Signature: not the one\n")
    (tmp_path / "fake" / "listed.txt").write_text("y")
    listed = [f.relative_path for f in hash_data_files(tmp_path)]
    assert listed == ["fake/CACHEDIR.TAG", "fake/listed.txt", "kept/table.csv"]
    tag = (tmp_path / "kept" / "work" / "CACHEDIR.TAG").read_bytes()
    assert tag.startswith(b"Signature: 8a477f597d28d172789f06886806bc55")  # the specification's signature
    mark_cache_dir(tmp_path / "kept" / "work", "another purpose")  # an existing valid tag is kept as it is
    assert (tmp_path / "kept" / "work" / "CACHEDIR.TAG").read_bytes() == tag


def test_cli_build_pages_index_provenance_and_skip(toy_built):
    _, data, out, stdout = toy_built
    assert re.search(r"built\s+01_table\.html", stdout)
    assert re.search(r"skipped\s+02_skipped\.html\s+missing teacher_audit\.parquet", stdout)

    page = (out / "01_table.html").read_text()
    digest = hashlib.sha256((data / "toy.parquet").read_bytes()).hexdigest()
    assert GENERATOR_MARK in page
    assert digest in page
    assert f"kintsugi {dist_version('kintsugi')}" in page
    assert FIGURE.search(page)  # the figure is embedded, not linked
    assert "Toy heading" in page and "rows seen: 3" in page
    assert "DATA_DIR = Path" not in page  # code is hidden by default
    # the kernel runs in this environment (its venv), not whatever `python` is first on PATH; sys.prefix
    # rather than sys.executable because a console script's shebang may name python3 where pytest ran python
    assert f"kernel environment: {sys.prefix}" in page

    skipped = (out / "02_skipped.html").read_text()
    assert "Skipped:" in skipped and "teacher_audit.parquet" in skipped and digest in skipped
    assert "a skipped notebook must never run" not in skipped

    index = (out / "index.html").read_text()
    assert 'href="01_table.html"' in index and 'href="02_skipped.html"' in index
    assert re.search(r"skipped</span> — <code>teacher_audit\.parquet</code> absent", index)
    assert digest in index and f"kintsugi {dist_version('kintsugi')}" in index


def _external_resources(page: str) -> list[str]:
    """Every script/stylesheet reference and JavaScript import of ``page`` that leaves the file."""
    found = re.findall(r"<script\b[^>]*\bsrc\s*=\s*[\"']?([^\"' >]+)", page, flags=re.I)
    found += re.findall(r"<link\b[^>]*\bhref\s*=\s*[\"']?([^\"' >]+)", page, flags=re.I)
    found += re.findall(r"""import\(\s*["'](https?://[^"']+)""", page)
    found += re.findall(r"@import\s+(?:url\()?[\"']?(https?://[^\"') ]+)", page)
    return found


def test_pages_are_self_contained_with_math_as_mathml(toy_built):
    _, _, out, _ = toy_built
    for name in ("01_table.html", "02_skipped.html", "index.html"):
        page = (out / name).read_text()
        assert _external_resources(page) == [], name
        assert "cdnjs" not in page and "MathJax" not in page and "require.js" not in page, name
    page = (out / "01_table.html").read_text()
    # the formula is rendered here, as MathML the browser draws without any script
    math = re.search(r"<math [^>]*>(.*?)</math>", page, flags=re.S)
    assert math is not None and "<mi>τ</mi>" in math.group(1) and "<mover" in math.group(1)  # tau, hat
    assert "\\hat p" not in page
    assert "<code>$HOME</code>" in page  # code spans keep their dollar signs


def test_external_resource_finder_sees_cdn_scripts():
    # the detector itself must be able to fail: the stock nbconvert lab template loads MathJax from a CDN
    page = '<script src="https://cdnjs.example/mathjax.js"></script><link rel="stylesheet" href="http://x/a.css">'
    assert _external_resources(page) == ["https://cdnjs.example/mathjax.js", "http://x/a.css"]


def test_build_output_and_pages_carry_no_kernel_transport_warning(toy_built):
    _, _, out, output = toy_built
    assert "without encryption" not in output and "IPKernelApp" not in output
    assert "frozen modules" not in output  # debugpy's stderr note
    for page in out.glob("*.html"):
        text = page.read_text()
        assert "without encryption" not in text and "IPKernelApp" not in text, page.name


def test_data_hashes_come_after_the_content_collapsed(toy_built):
    _, data, out, output = toy_built
    page = (out / "01_table.html").read_text()
    digest = hashlib.sha256((data / "toy.parquet").read_bytes()).hexdigest()
    details = page.index('<details class="kintsugi-provenance">')
    assert page.index("Toy heading") < details < page.index(digest) < page.index("</details>")
    # progress: one line per page with its time, and the summary line
    assert re.search(r"built\s+01_table\.html\s+\d+\.\d s", output)
    assert re.search(r"1 built, 1 skipped of 2 pages", output)


def test_markdown_math_conversion_rules():
    text = markdown_math_to_mathml(r"costs \$5, $x_1$ and `$y$`, then $$\frac{a}{b}$$ and $ 3 $")
    assert text.count("<math ") == 2 and 'display="block"' in text
    assert r"\$5" in text and "`$y$`" in text and "$ 3 $" in text  # escaped, code, spaced: untouched
    with pytest.raises(MathRenderError, match=r"x\^"):
        markdown_math_to_mathml("a broken $x^$ formula")


def test_rebuild_is_byte_identical_and_replaces_only_own_pages(toy_built, tmp_path):
    analyses, data, out, _ = toy_built
    again = tmp_path / "again"
    again.mkdir()
    (again / "notes.html").write_text("<p>a reader's own file</p>")
    (again / "99_removed.html").write_text(f"<html><head>{GENERATOR_MARK}</head></html>")
    build_reports(data, again, analyses, jobs=1, show_code=False)
    # compare digests: a failing byte comparison of whole pages makes pytest's diff run for many minutes
    first = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.glob("*.html")}
    second = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in again.glob("*.html")
              if p.name != "notes.html"}
    assert second == first  # same data → same bytes, and the stale page of a removed notebook is gone
    assert (again / "notes.html").exists()


TOY_BURSTS_NB = '''\
# %% [markdown]
# # Prints in bursts
#
# Do prints that reach the builder at different times make one block?

# %%
REQUIRES = []
import sys, time
print("first burst", flush=True)
time.sleep(0.6)  # longer than ipykernel's 0.2 s flush interval: a second stream message
print("second burst")
sys.stdout.flush()
time.sleep(0.6)
print("", end="", flush=True)  # an empty write: nothing to show
_ = sys.stderr.write("")

# %%
print("before the figure")
import matplotlib.pyplot as plt
fig, ax = plt.subplots(figsize=(2, 2))
ax.plot([0, 1], [0, 1])
plt.show()
print("after the figure")
'''


def test_output_collection_does_not_depend_on_flush_timing(tmp_path):
    from kintsugi_stats.reporting.execution import execute_notebook

    analyses = tmp_path / "analyses"
    _write(analyses, "01_bursts.py", TOY_BURSTS_NB)
    (tmp_path / "data").mkdir()
    (spec,) = discover_notebooks(analyses)
    executed = execute_notebook(spec, tmp_path / "data", timeout_s=120)
    first, second = [c for c in executed.notebook.cells if c.cell_type == "code"]
    # the two bursts arrive as two stream messages (0.6 s apart) and become one block; the empty writes vanish
    assert [(o.output_type, o.get("name"), o.get("text")) for o in first.outputs] == [
        ("stream", "stdout", "first burst\nsecond burst\n")]
    # streams on either side of a figure stay apart, in order
    assert [o.output_type for o in second.outputs] == ["stream", "display_data", "stream"]
    assert second.outputs[0].text == "before the figure\n" and second.outputs[2].text == "after the figure\n"
    out = tmp_path / "out"
    build_reports(tmp_path / "data", out, analyses, jobs=1)
    again = tmp_path / "again"
    build_reports(tmp_path / "data", again, analyses, jobs=1)
    page = (out / "01_bursts.html").read_text()
    assert page.count("first burst") == 1 and re.search(r"first burst\s*\nsecond burst", page)
    assert (out / "01_bursts.html").read_bytes() == (again / "01_bursts.html").read_bytes()


def test_normalize_outputs_merges_adjacent_streams_of_one_name_only():
    import nbformat

    from kintsugi_stats.reporting.execution import normalize_outputs

    out = nbformat.v4.new_output
    cell = nbformat.v4.new_code_cell("x", outputs=[
        out("stream", name="stdout", text="a\n"), out("stream", name="stdout", text="b\n"),
        out("stream", name="stderr", text="warn\n"), out("stream", name="stdout", text="   \n"),
        out("stream", name="stdout", text=["c\n", "d\n"]), out("display_data", data={}),
        out("display_data", data={"text/plain": "table"}), out("stream", name="stdout", text="e\n")])
    nb = nbformat.v4.new_notebook(cells=[cell, nbformat.v4.new_markdown_cell("text")])
    normalize_outputs(nb)
    assert [(o.output_type, o.get("name"), o.get("text")) for o in nb.cells[0].outputs] == [
        ("stream", "stdout", "a\nb\n"), ("stream", "stderr", "warn\n"), ("stream", "stdout", "   \nc\nd\n"),
        ("display_data", None, None), ("stream", "stdout", "e\n")]
    nbformat.validate(nb)


def test_failing_cell_is_named_and_out_is_untouched(toy):
    analyses, data, out = toy
    _write(analyses, "03_fails.py", TOY_FAILING_NB)
    out.mkdir()
    (out / "index.html").write_text("previous build")
    with pytest.raises(ReportBuildError) as info:
        build_reports(data, out, analyses, jobs=2, show_code=True)
    (failure,) = info.value.failures
    assert failure.notebook.name == "03_fails.py"
    assert failure.cell_index == 2 and failure.code_cell_number == 2
    assert failure.source_line == 10  # the second code cell's "# %%" marker in TOY_FAILING_NB
    assert failure.ename == "ValueError" and "NaN in rows [3]" in failure.evalue
    assert "03_fails.py" in str(info.value) and "code cell 2" in str(info.value)
    assert "y = x + 1" in str(info.value)
    assert (out / "index.html").read_text() == "previous build"
    assert not (out / "01_table.html").exists()
    assert not list(out.parent.glob(".out.staging-*"))


def test_cli_failure_exit_codes(tmp_path):
    analyses = tmp_path / "analyses"
    _write(analyses, "03_fails.py", TOY_FAILING_NB)
    (tmp_path / "data").mkdir()
    runner = CliRunner()
    args = ["report", "build", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "out"),
            "--analyses", str(analyses)]
    bad = runner.invoke(app, args)
    assert bad.exit_code == 1
    assert "03_fails.py" in bad.output and "code cell 2" in bad.output and "NaN in rows [3]" in bad.output
    missing = runner.invoke(app, ["report", "build", "--data", str(tmp_path / "nope"), "--out", str(tmp_path)])
    assert missing.exit_code == 2 and "nope" in missing.output


# ---------------------------------------------------------------------------------------------------
# The real analyses/ notebooks on fixture data
# ---------------------------------------------------------------------------------------------------

# Headings each page must show (the tables a reader comes for).
EXPECTED_HEADINGS = {
    "01": ["Recoverability curves", "Curve summary"],
    "02": ["Historical structure", "paper (Isaac Lab)"],
    "03": ["Coverage under adaptive stopping", "Trials used"],
    "04": ["State-bootstrap", "paper (Isaac Lab)"],
    "05": ["Teacher agreement", "paper (Isaac Lab)"],
    "06": ["R_q", "paper (Isaac Lab)", "S_v(B) on the three axes"],
    "07": ["Nominal evaluation", "paper (Isaac Lab)"],
    "08": ["Do the intervals and tests hold their level", "The generative models", "Measured rates",
           "Power of the comparisons"],
    "11": ["Table IV", "paper (Isaac Lab)", "Attempts within a state", "Paired differences",
           "Protocol A by difficulty bin",
           "What the recovery data cost to acquire", "Leakage audit", "Campaign time per stage",
           "Projected campaign time",
           "Units not yet run"],
}


@pytest.fixture(scope="module")
def built(fixture_reports):
    """Every page on the fixture tables (built once per test run, tests/conftest.py)."""
    return fixture_reports


def test_every_analysis_page_builds_with_headings_images_and_no_errors(built):
    root, result = built
    specs = discover_notebooks(ANALYSES)
    status = {p.notebook.name: p for p in result.pages}
    assert set(EXPECTED_HEADINGS) <= {s.name[:2] for s in specs}
    for spec in specs:
        if spec.name[:2] in EXPECTED_HEADINGS:
            assert status[spec.name].status == "built", result.to_frame()
        elif status[spec.name].status == "skipped":  # a later page whose tables the fixture lacks
            assert status[spec.name].missing, spec.name
            continue
        page = (root / "reports" / spec.page).read_text()
        # a build with an error cell raises; also keep pages free of tracebacks and stderr (warnings)
        assert "Traceback" not in page, spec.name
        assert 'data-mime-type="application/vnd.jupyter.stderr"' not in page, spec.name
        assert FIGURE.search(page), spec.name
        assert _external_resources(page) == [], spec.name
        for heading in EXPECTED_HEADINGS.get(spec.name[:2], []):
            assert heading in page, (spec.name, heading)
    index = (root / "reports" / "index.html").read_text()
    for spec in specs:
        assert f'href="{spec.page}"' in index


def test_pages_show_numbers_that_match_independent_counts(built):
    root, _ = built
    data, reports = root / "data", root / "reports"
    nominal = pd.read_parquet(data / "nominal_episodes.parquet")
    k, n = int(nominal["success"].sum()), len(nominal)
    lower, upper = proportion_confint(k, n, alpha=0.05, method="wilson")  # statsmodels Wilson
    page = (reports / "07_nominal_evaluation.html").read_text()
    assert f"{k}/{n}" in page and f"[{100 * lower:.2f}, {100 * upper:.2f}]" in page
    assert "223/224" in page  # the paper's count beside ours (docs/method.md §5), never in its place

    audit = pd.read_parquet(data / "teacher_audit.parquet")
    page = (reports / "05_teacher_agreement.html").read_text()
    for expert, rows in audit.groupby("expert_id"):
        assert f"{int(rows['success'].sum())}/{len(rows)}" in page, expert
    assert "630/1280" in page

    branch = pd.read_parquet(data / "branch_outcomes.parquet")
    page = (reports / "04_state_bootstrap.html").read_text()
    assert f"{100 * branch['success'].mean():.2f}" in page  # pooled rate of all continuations
    assert "[62.22, 75.33]" in page


def test_page_08_shows_every_measured_rate_with_its_monte_carlo_error(built):
    root, _ = built
    coverage = pd.read_parquet(root / "data" / "coverage.parquet")
    text = _text((root / "reports" / "08_statistical_coverage.html").read_text())
    assert f"{len(coverage)} measured rates from {coverage['check'].nunique()} checks" in text
    for row in coverage.itertuples(index=False):
        # the page shows rate and 2 MC SE in percent; recomputed here from the binomial SD of a proportion
        two_se = 200 * np.sqrt(row.rate * (1 - row.rate) / row.n_replicates)
        assert f"{100 * row.rate:.1f}" in text and f"{two_se:.1f}" in text, row.setting
        assert row.model in text
    assert "censored_share" in text and "mean_estimate" in text


def _text(page: str) -> str:
    """The page's visible text: tags dropped, entities decoded, whitespace collapsed."""
    body = re.sub(r"<(style|script)\b.*?</\1>", " ", page, flags=re.S)
    return re.sub(r"\s+", " ", html.unescape(re.sub(r"<[^>]+>", " ", body)))


def test_page_07_shows_every_teacher_in_paper_order_with_wilson_on_episodes(built):
    root, _ = built
    teachers = pd.read_parquet(root / "data" / "teacher_nominal_episodes.parquet")
    text = _text((root / "reports" / "07_nominal_evaluation.html").read_text())
    for policy, rows in teachers.groupby("policy_id"):
        k, n = int(rows["success"].sum()), len(rows)
        lower, upper = proportion_confint(k, n, alpha=0.05, method="wilson")  # statsmodels Wilson
        assert f"{k}/{n}" in text and f"[{100 * lower:.2f}, {100 * upper:.2f}]" in text, policy
    # the fixture lists s2026 first; the page follows the paper's order 42 / 1234 / 2026
    assert text.index("ours: PPO s42") < text.index("ours: PPO s1234") < text.index("ours: PPO s2026")


def test_page_05_recovery_interval_resamples_states_not_attempts(built):
    root, _ = built
    audit = pd.read_parquet(root / "data" / "teacher_audit.parquet")
    text = _text((root / "reports" / "05_teacher_agreement.html").read_text())
    assert text.index("ours: PPO s42") < text.index("ours: PPO s1234") < text.index("ours: PPO s2026")
    assert "states resampled" in text
    for expert, rows in audit.groupby("expert_id"):
        seed = expert.removeprefix("ppo-seed")
        shown = re.search(rf"ours: PPO s{seed} \d+/\d+ \d+ × 5 [\d.]+ % \[([\d.]+), ([\d.]+)\]", text)
        assert shown is not None, expert
        low, high = float(shown.group(1)), float(shown.group(2))
        # independent value: scipy's bootstrap over states (per-state successes and attempts, paired)
        per_state = rows.groupby("state_id")["success"].agg(["sum", "size"])
        reference = stats.bootstrap(
            (per_state["sum"].to_numpy(float), per_state["size"].to_numpy(float)),
            lambda x, m, axis=-1: x.sum(axis=axis) / m.sum(axis=axis), paired=True, vectorized=True,
            n_resamples=4000, method="percentile", random_state=np.random.default_rng(7),
        ).confidence_interval
        assert abs(low - 100 * reference.low) < 2.5 and abs(high - 100 * reference.high) < 2.5, expert
        # attempts of one state are correlated: the state interval is wider than Wilson on 200 attempts
        naive = proportion_confint(int(rows["success"].sum()), len(rows), method="wilson")
        assert high - low > 100 * (naive[1] - naive[0]), expert


def test_page_02_fills_paper_cells_from_its_counts_with_wilson(built):
    root, _ = built
    text = _text((root / "reports" / "02_historical_structure.html").read_text())
    # paper Sec. V-B: stable frontiers 0 / 77 / 126 of 127 episodes at tau = 0.1 / 0.2 / 0.5
    for count, derived in ((0, True), (77, False), (126, True)):
        lower, upper = proportion_confint(count, 127, alpha=0.05, method="wilson")  # statsmodels
        cell = f"{100 * count / 127:.1f} % [{100 * lower:.1f}, {100 * upper:.1f}]" + (" †" if derived else "")
        assert cell in text, cell
    lower, upper = proportion_confint(96, 127, alpha=0.05, method="wilson")  # 75.6 % non-monotone = 96/127
    assert f"75.6 % [{100 * lower:.1f}, {100 * upper:.1f}] †" in text


def test_page_02_makes_the_source_corpus_primary_and_splits_it_by_source_group(built):
    root, _ = built
    data = root / "data"
    text = _text((root / "reports" / "02_historical_structure.html").read_text())
    episodes = pd.read_parquet(data / "source_corpus" / "source_episodes.parquet")
    historical = episodes[episodes["historical"] & ~episodes["success"]]
    assert f"{len(historical)} of {len(historical)} historical failed episodes" in text
    for column in ("corpus: all", "corpus: V0 (visuomotor)", "corpus: PPO teacher s42", "degraded expert (comparison)"):
        assert column in text, column
    # independent count: states whose continuations differ in outcome, from the raw corpus trials
    corpus = pd.read_parquet(data / "branch_outcomes_corpus.parquet")
    p_hat = corpus[corpus["source_episode_id"].isin(set(historical["episode_id"]))].groupby("state_id")["success"].mean()
    interior = int(((p_hat > 0) & (p_hat < 1)).sum())
    assert f"{100 * interior / len(p_hat):.1f} ({interior})" in text


def test_page_03_shows_the_campaign_record_beside_the_paper(built):
    root, _ = built
    record = pd.read_parquet(root / "data" / "branch_campaigns.parquet")
    text = _text((root / "reports" / "03_adaptive_ladder.html").read_text())
    launches, wall = int(record["batch_launches"].sum()), record["wall_time_s"].sum()
    assert re.search(rf"batch launches {launches} 2825 branching wall time \(s\) {wall:.1f} 17779", text)
    assert "Monte-Carlo 95 %" in text


def test_optional_notebooks_and_sections_without_their_tables(tmp_path):
    write_fixture_data(tmp_path / "data", with_teacher_audit=False, with_downstream=False,
                       with_campaign_record=False, with_teacher_nominal=False, with_corpus=False)
    result = build_reports(tmp_path / "data", tmp_path / "reports", ANALYSES,
                           only=["02", "03", "05", "06", "07", "11"])
    assert {p.notebook.name[:2]: p.status for p in result.pages} == {
        "02": "built", "03": "built", "05": "skipped", "06": "skipped", "07": "built", "11": "skipped"}
    page02 = _text((tmp_path / "reports" / "02_historical_structure.html").read_text())
    assert "falls back to the degraded-expert campaign" in page02 and "corpus: all" not in page02
    index = (tmp_path / "reports" / "index.html").read_text()
    assert "teacher_audit.parquet</code> absent" in index
    assert "downstream/training_manifest.parquet</code> absent" in index
    assert "downstream/units.parquet</code> absent" in index
    assert "branch_campaigns.parquet is absent" in _text((tmp_path / "reports" / "03_adaptive_ladder.html").read_text())
    page07 = _text((tmp_path / "reports" / "07_nominal_evaluation.html").read_text())
    assert "teacher_nominal_episodes.parquet is absent" in page07 and "PPO s42 " not in page07.split("paper")[0]


def _seed_rates(data: Path, pattern: str) -> np.ndarray:
    """Per-seed success rates of the eval files matching ``pattern`` (one file per seed), seed order."""
    paths = sorted((data / "downstream" / "eval").glob(pattern))
    return np.array([pd.read_parquet(p)["success"].mean() for p in paths])


def test_downstream_pages_build_without_errors(built):
    root, result = built
    pages = [p for p in result.pages if p.notebook.name[:2] in ("06", "11")]
    assert {p.notebook.name[:2]: p.status for p in pages} == {"06": "built", "11": "built"}
    for page in pages:
        text = (root / "reports" / page.notebook.page).read_text()
        assert "Traceback" not in text and 'data-mime-type="application/vnd.jupyter.stderr"' not in text
        assert FIGURE.search(text), page.notebook.name
        for heading in EXPECTED_HEADINGS[page.notebook.name[:2]]:
            assert heading in text, (page.notebook.name, heading)


def test_page_11_table_iv_cell_difference_and_missing_units(built):
    root, _ = built
    data = root / "data"
    text = _text((root / "reports" / "11_downstream_comparison.html").read_text())
    # the leakage audit: the fixture's 2 planted seeds, summed over the 2 key kinds both sides carry
    assert "overlapping keys in all: 2" in text
    assert "training_manifest.parquet protocol_a_frozen.parquet episode_id, seed 52 39 2" in text
    # Table IV, V3 under difficulty matching on Protocol A: mean of the three seeds' rates, t on 2 df (scipy)
    rates = _seed_rates(data, "V3_difficulty_b1_s*__A_recovery.parquet")
    low, high = stats.t.interval(0.95, len(rates) - 1, loc=rates.mean(), scale=stats.sem(rates))
    k = sum(int(pd.read_parquet(p)["success"].sum())
            for p in (data / "downstream" / "eval").glob("V3_difficulty_b1_s*__A_recovery.parquet"))
    cell = (f"V3 {100 * rates.mean():.1f} % [{100 * max(low, 0):.1f}, {100 * min(high, 1):.1f}] "
            f"{100 * rates.std(ddof=1):.1f} 42, 1234, 2026 {k}/72 34.6 %")
    assert cell in text
    # V0's clean-track rows come from the issue-11 files under vla/
    v0_clean = [pd.read_parquet(data / "vla" / f"v0_s{s}_eval_clean_nominal.parquet")["success"]
                for s in (42, 1234, 2026)]
    assert f"B_clean V0 {100 * np.mean([r.mean() for r in v0_clean]):.1f} % [" in text
    # V3 − V2 on A_difficulty: Welch's t on the seed-level rates (scipy)
    v2 = _seed_rates(data, "V2_difficulty_b1_s*__A_recovery.parquet")
    welch = stats.ttest_ind(rates, v2, equal_var=False)
    ci = welch.confidence_interval(0.95)
    assert (f"A_difficulty V3 − V2 {100 * (rates.mean() - v2.mean()):.2f} {100 * ci.low:.2f} {100 * ci.high:.2f}"
            in text)
    assert "margin (pp)" in text and "-5.0" in text
    # V4's Protocol G runs and one frame-budget evaluation are not run yet: shown as such and listed
    assert "V4 not run yet" in text.split("Table IV: ours")[1].split("Paired differences")[0]
    for unit in ("eval/V4_difficulty_b1_s42__G_recovery", "eval/V4_frame_budget_b1_s2026__A_recovery"):
        assert unit in text
    assert "4 of 121 planned units not yet run" in text
    # acquisition: the measurement (branch-campaign steps) is charged to V2-V4, not to V1
    corpus = pd.read_parquet(data / "branch_outcomes_corpus.parquet")
    assert f"{corpus['policy_steps'].sum():,.0f} simulator steps" in text
    assert re.search(r"measurement simulator steps \(charged\) 0 [\d,]+ [\d,]+ [\d,]+", text)


def test_page_11_counts_mixed_policy_state_pairs_from_the_files(built):
    root, _ = built
    text = _text((root / "reports" / "11_downstream_comparison.html").read_text())
    section = text.split("Attempts within a state")[1].split("Paired differences")[0]
    # V3 under difficulty matching on Protocol A, counted by hand from its three eval files
    rows = pd.concat([pd.read_parquet(p) for p in sorted(
        (root / "data" / "downstream" / "eval").glob("V3_difficulty_b1_s*__A_recovery.parquet"))])
    pairs = rows.groupby(["training_seed", "start_id"])["success"].agg(["sum", "size"])
    mixed = int(((pairs["sum"] > 0) & (pairs["sum"] < pairs["size"])).sum())
    pooled, mean_over_pairs = rows["success"].mean(), (pairs["sum"] / pairs["size"]).mean()
    values = [3, rows["start_id"].nunique(), len(pairs), pairs["size"].mean(), mixed,
              round(100 * mixed / len(pairs), 1), round(100 * pooled, 1), round(100 * mean_over_pairs, 1)]
    cell = "V3 " + " ".join(rf"{re.escape(f'{v:g}')}(?:\.0+)?" for v in values)  # pandas may print 2 as 2.0
    assert re.search(cell, section), (cell, section)


def test_page_06_r_q_at_the_paper_level_from_the_runs(built):
    root, _ = built
    data = root / "data"
    text = _text((root / "reports" / "06_efficiency_rq.html").read_text())
    budgets = np.array([0.5, 1.0, 1.5])

    def curve(variant):
        return np.array([_seed_rates(data, f"{variant}_difficulty_b{b:g}_s*__A_recovery.parquet").mean()
                         for b in budgets])

    def first_crossing(success, q):  # inf{B : S(B) >= q} on the linear interpolation, by hand
        j = int(np.argmax(success >= q))
        assert j > 0 and success[j] >= q, "the fixture curves cross q inside the budgets"
        return budgets[j - 1] + (q - success[j - 1]) * (budgets[j] - budgets[j - 1]) / (success[j] - success[j - 1])

    b_uniform, b_targeted = first_crossing(curve("V2"), 0.34), first_crossing(curve("V3"), 0.34)
    assert (f"demonstrations 34.0 % (paper (demonstrations)) {b_uniform:.3f} {b_targeted:.3f} "
            f"{b_uniform / b_targeted:.3f}") in text
    assert "demonstrations 34.0 % (paper (Isaac Lab)) 1.333 0.925 1.44" in text
    assert "ours: overlap midpoint" in text and "cost_sim_steps" in text


@pytest.mark.slow
def test_rebuild_of_seeded_analyses_gives_identical_pages(built, tmp_path):
    root, _ = built
    again = build_reports(root / "data", tmp_path / "again", ANALYSES, only=["03", "04"], jobs=2)
    for page in again.pages:
        assert (tmp_path / "again" / page.notebook.page).read_bytes() == (
            root / "reports" / page.notebook.page
        ).read_bytes(), page.notebook.name


def test_data_dir_env_name_is_documented_in_notebooks():
    for spec in discover_notebooks(ANALYSES):
        assert DATA_DIR_ENV in spec.source.read_text() or not spec.requires, spec.name


def _readme_commands() -> tuple[str, str]:
    block = (REPO / "README.md").read_text().split("```bash\n", 1)[1].split("```", 1)[0]
    commands = [line for line in block.splitlines() if line.strip() and not line.startswith("#")]
    assert len(commands) == 2, commands  # exactly two set-up commands
    return commands[0], commands[1]


def test_both_readme_commands_and_ci_install_with_the_core_constraints():
    main_job, tests_job = _readme_commands()
    for command in (main_job, tests_job):
        assert "pip install -e " in command and "-c .ci/constraints-core.txt" in command, command
    ci = (REPO / ".ci/run").read_text()
    assert tests_job in ci.splitlines()  # .ci/run calls README command 2 verbatim
    assert 'pip install -q -e ".[test]" -c .ci/constraints-core.txt' in ci  # and the core venv likewise


def test_core_constraints_pin_exactly_the_installed_core_closure():
    """The lock names every distribution the core install pulls in, at the version installed here (the
    pages list these versions, and figures depend on them: an unpinned one makes builds differ)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("lock_core", REPO / ".ci" / "lock_core.py")
    lock_core = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lock_core)
    lines = (REPO / ".ci/constraints-core.txt").read_text().splitlines()
    pinned = dict(line.split("==") for line in lines if line and not line.startswith("#"))
    closure = lock_core.core_closure()
    assert set(closure) == set(pinned), (sorted(set(closure) - set(pinned)), sorted(set(pinned) - set(closure)))
    for name in ("numpy", "pandas", "matplotlib", "nbclient", "nbconvert", "scipy", "statsmodels", "pyarrow"):
        assert name in pinned, name
    differing = {name: (pinned[name], closure[name]) for name in pinned if closure[name] != pinned[name]}
    assert not differing, f"installed versions differ from .ci/constraints-core.txt: {differing}"
    # every pin installs on the oldest Python pyproject admits (Debian bookworm's 3.11.2 among them)
    floor = lock_core.python_floor()
    assert str(floor) == "3.11"
    assert lock_core.pins_excluding(floor, pinned) == {}
