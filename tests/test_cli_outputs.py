"""Outputs and inputs checked before the work: no default writes over a shipped file, side files derive from
the output named, unwritable outputs and bad labels fail at the start, a checkpoint carries its image size,
and a headless machine gets an OpenGL backend (or one line saying what to set).

Runs on the core install: every command here stops at its checks, before the simulator would be needed
(``require_extra`` is stubbed where a command names its extra first).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from kintsugi_sim.cli import app
from kintsugi_sim.commands import _cli_errors
from kintsugi_stats.layout import branch_campaigns_beside

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()

#: Command modules that name their extra before the output checks.
_EXTRA_CHECKING = ("sim", "teacher", "recovery", "protocol_g", "policy", "demos", "downstream")


@pytest.fixture()
def simulator_present(monkeypatch):
    """Pretend every extra is installed: the checks under test come after ``require_extra``."""
    for module in _EXTRA_CHECKING:
        monkeypatch.setattr(f"kintsugi_sim.commands.{module}.require_extra", lambda *a, **k: None)


def _one_error_line(result, *needles) -> str:
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _shipped_files() -> list[str]:
    """The files under data/ and reports/ that git tracks (all files there when git is unavailable)."""
    try:
        listed = subprocess.run(["git", "ls-files", "data", "reports"], cwd=REPO, capture_output=True, text=True,
                                check=True).stdout.split("\n")
        return [name for name in listed if name and (REPO / name).is_file()]
    except (OSError, subprocess.CalledProcessError):
        return [str(p.relative_to(REPO)) for folder in ("data", "reports") for p in (REPO / folder).rglob("*")
                if p.is_file()]


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for folder in ("data", "reports") for p in sorted((root / folder).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def shipped_copy(tmp_path_factory) -> Path:
    """A copy of the repository's shipped data/ and reports/ files, in the same layout."""
    root = tmp_path_factory.mktemp("repo_copy")
    for name in _shipped_files():
        target = root / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, target)
    return root


# Every command with an output option, run with its defaults (plus the required options that are inputs),
# with the shipped file its default output would replace and the words of its refusal.
DEFAULT_INVOCATIONS = [
    (["sim", "nominal"], "data/nominal_episodes.parquet", "already exists"),
    (["sim", "branch"], "data/branch_outcomes.parquet", "already exists"),
    (["sim", "corpus", "--part", "v0=data/source_corpus", "--failures", "v0=1"],
     "data/source_corpus/snapshots.parquet", "already exists"),
    (["teacher", "train", "--seed", "42"], "data/teachers/teacher_s42.pt", "already exists"),
    (["teacher", "eval"], "data/teacher_nominal_episodes.parquet", "already exists"),
    (["teacher", "audit"], "data/teacher_audit.parquet", "already exists"),
    (["recovery", "select"], "data/recovery/recovery_starts.parquet", "already exists"),
    (["recovery", "protocol-a"], "data/recovery/protocol_a_frozen.parquet", "written once"),
    (["protocol-g", "conditions"], "data/protocol_g/conditions.parquet", "already exists"),
    (["protocol-g", "pool"], "data/protocol_g/pool.parquet", "already exists"),
    (["protocol-g", "calibrate"], "data/protocol_g/calibration_outcomes.parquet", "already exists"),
    (["protocol-g", "freeze"], "data/protocol_g/frozen_set.parquet", "already exists"),
    (["protocol-g", "evaluate"], "data/protocol_g/teacher_eval.parquet", "already exists"),
    (["report", "build", "--data", "data"], "reports/index.html", "--out: missing"),
]


@pytest.mark.parametrize("args, shipped, refusal", DEFAULT_INVOCATIONS,
                         ids=[" ".join(a[:2]) for a, _, _ in DEFAULT_INVOCATIONS])
def test_defaults_never_modify_a_shipped_file(args, shipped, refusal, shipped_copy, simulator_present, monkeypatch):
    if not (shipped_copy / shipped).is_file():
        # never run a command whose default output is not shipped in this checkout: it would do the work
        pytest.skip(f"{shipped} is not a shipped (tracked) file in this checkout")
    before = _digests(shipped_copy)
    monkeypatch.chdir(shipped_copy)
    _one_error_line(runner.invoke(app, args), refusal)
    after = _digests(shipped_copy)
    assert after == before  # no shipped file changed, and no file appeared under data/ or reports/


def test_force_lets_an_existing_output_through_and_refuses_without_it(tmp_path, capsys):
    existing = tmp_path / "table.parquet"
    existing.write_bytes(b"old")
    assert _cli_errors.check_output(existing, "--out", force=True) == existing
    with pytest.raises(typer.Exit) as stop:
        _cli_errors.check_output(existing, "--out", force=False)
    assert stop.value.exit_code == 2
    line = capsys.readouterr().err.strip()
    assert line.startswith("error: --out: ") and str(existing) in line and "--force" in line
    assert existing.read_bytes() == b"old"
    fresh = tmp_path / "new" / "deeper" / "table.parquet"
    assert _cli_errors.check_output(fresh, "--out", force=False) == fresh
    assert not fresh.parent.exists()  # the check creates nothing


def test_rollouts_default_is_a_new_folder_and_a_second_run_there_is_refused(tmp_path, simulator_present,
                                                                            monkeypatch):
    help_text = " ".join(runner.invoke(app, ["sim", "rollouts", "--help"]).output.split())
    assert "[default: source_rollouts]" in help_text
    monkeypatch.chdir(tmp_path)
    (tmp_path / "source_rollouts").mkdir()
    (tmp_path / "source_rollouts" / "snapshots.parquet").write_bytes(b"an earlier run's table")
    _one_error_line(runner.invoke(app, ["sim", "rollouts"]), "source_rollouts/snapshots.parquet", "--force")
    assert (tmp_path / "source_rollouts" / "snapshots.parquet").read_bytes() == b"an earlier run's table"


def test_branch_campaign_record_derives_from_out(tmp_path, shipped_copy, simulator_present):
    assert branch_campaigns_beside(Path("d/branch_outcomes_corpus.parquet")) == Path("d/branch_campaigns_corpus.parquet")
    assert branch_campaigns_beside(Path("d/branch_outcomes.parquet")) == Path("d/branch_campaigns.parquet")
    assert branch_campaigns_beside(Path("d/mine.parquet")) == Path("d/mine_campaigns.parquet")
    first = tmp_path / "first"
    first.mkdir()
    record = first / "branch_campaigns_x.parquet"
    record.write_bytes(b"first run's record")
    # a second campaign into another --out must not touch the first one's record, nor data/'s
    args = ["sim", "branch", "--data", str(shipped_copy / "data"), "--out", str(first / "branch_outcomes_x.parquet")]
    _one_error_line(runner.invoke(app, args), "--campaign-out", "campaign record", str(record))
    assert record.read_bytes() == b"first run's record"
    same = ["sim", "branch", "--data", str(shipped_copy / "data"), "--out", str(tmp_path / "o.parquet"),
            "--campaign-out", str(tmp_path / "o.parquet")]
    _one_error_line(runner.invoke(app, same), "--campaign-out", "is --out itself")


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc, a folder no file can be created in")
@pytest.mark.parametrize("args", [
    ["sim", "rollouts", "--out-dir", "/proc/nope"],
    ["sim", "nominal", "--out", "/proc/nope/nominal.parquet"],
    ["policy", "eval", "--checkpoint", "data/vla/v0_s42", "--out", "/proc/nope/eval.parquet"],
    ["teacher", "train-scratch", "--out", "/proc/nope"],
    ["report", "build", "--data", "data", "--out", "/proc/nope"],
])
def test_unwritable_outputs_fail_at_the_start(args, simulator_present, monkeypatch):
    monkeypatch.chdir(REPO)
    _one_error_line(runner.invoke(app, args), "/proc/nope", "cannot write")


def test_output_under_a_file_is_named(tmp_path, simulator_present):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    _one_error_line(runner.invoke(app, ["sim", "nominal", "--out", str(blocker / "sub" / "n.parquet")]),
                    "is a file, not a folder", str(blocker))


@pytest.mark.parametrize("option, value, choices", [
    ("--track", "sideways", ["clean", "disturbed", "recovery"]),
    ("--protocol", "Z", ["'A'", "'B'", "'G'"]),
    ("--matching", "random", ["difficulty", "frame_budget"]),
])
def test_eval_labels_are_checked_against_their_choices_at_start(option, value, choices, tmp_path):
    out = tmp_path / "eval.parquet"
    line = _one_error_line(runner.invoke(app, ["policy", "eval", "--checkpoint", str(tmp_path), "--out", str(out),
                                               option, value]), option, repr(value), *choices)
    assert not out.exists() and "Invalid value" not in line


def test_recovery_track_needs_frozen_states(tmp_path, simulator_present):
    _one_error_line(runner.invoke(app, ["policy", "eval", "--checkpoint", str(REPO / "data/vla/v0_s42"), "--out",
                                        str(tmp_path / "e.parquet"), "--track", "recovery"]), "--snapshots")


# ---------------------------------------------------------------------------------------------------
# A checkpoint carries the image size it was trained on
# ---------------------------------------------------------------------------------------------------

def _shipped_checkpoints() -> list[Path]:
    return sorted(p.parent.parent for p in REPO.glob("data/**/pretrained_model/config.json"))


def test_shipped_checkpoints_carry_the_size_their_demonstrations_were_rendered_at():
    from kintsugi_sim.policy.checkpoint import checkpoint_image_size

    checkpoints = _shipped_checkpoints()
    if not checkpoints:
        pytest.skip("no shipped checkpoints")
    # independent records of the render size: the V0 demos (data/README: demos record --image-size 96; the
    # shipped example demos are recorded the same way) and the downstream campaign's recording setting
    example = json.loads((REPO / "data/vla/example_demos/meta/info.json").read_text())
    v0_size = example["features"]["observation.images.scene"]["shape"][0]
    campaign_size = json.loads((REPO / "data/downstream/campaign.json").read_text())["image_size"]
    for folder in checkpoints:
        expected = campaign_size if "downstream" in folder.parts else v0_size
        assert checkpoint_image_size(folder) == expected, folder


def test_shipped_v0_checkpoint_needs_no_image_size_and_refuses_another(tmp_path, simulator_present):
    from kintsugi_sim.commands._source_options import checked_image_size

    checkpoint = REPO / "data/vla/v0_s42"
    if not checkpoint.is_dir():
        pytest.skip("shipped V0 checkpoint absent")
    assert checked_image_size(checkpoint, None) == 96
    assert checked_image_size(checkpoint, 96) == 96
    out = tmp_path / "e.parquet"
    _one_error_line(runner.invoke(app, ["policy", "eval", "--checkpoint", str(checkpoint), "--out", str(out),
                                        "--image-size", "7"]), "--image-size 7", "96 px")
    assert not out.exists()


def test_checkpoint_image_size_names_the_file_and_field(tmp_path):
    from kintsugi_sim.policy.checkpoint import checkpoint_image_size, dataset_image_size

    folder = tmp_path / "pretrained_model"
    folder.mkdir()
    config = {"input_features": {"observation.images.scene": {"shape": [3, 40, 40]},
                                 "observation.images.wrist": {"shape": [3, 40, 40]}}}
    (folder / "config.json").write_text(json.dumps(config))
    assert checkpoint_image_size(tmp_path) == 40  # a training --out folder holding pretrained_model/
    config["input_features"]["observation.images.wrist"]["shape"] = [3, 40, 32]
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match=r"config.json: field 'input_features.observation.images.wrist.shape'"):
        checkpoint_image_size(folder)
    with pytest.raises(FileNotFoundError, match="no config.json"):
        checkpoint_image_size(tmp_path / "nope")
    dataset = tmp_path / "ds"
    (dataset / "meta").mkdir(parents=True)
    info = {"features": {"observation.images.scene": {"shape": [48, 48, 3]},
                         "observation.images.wrist": {"shape": [48, 48, 3]}}}
    (dataset / "meta" / "info.json").write_text(json.dumps(info))
    assert dataset_image_size(dataset) == 48
    other = tmp_path / "ds2"
    (other / "meta").mkdir(parents=True)
    info["features"]["observation.images.scene"]["shape"] = [64, 64, 3]
    info["features"]["observation.images.wrist"]["shape"] = [64, 64, 3]
    (other / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="different image sizes"):
        dataset_image_size([dataset, other])


# ---------------------------------------------------------------------------------------------------
# OpenGL backend on a headless machine
# ---------------------------------------------------------------------------------------------------

def test_gl_backend_choice():
    from kintsugi_sim.gl_backend import GlBackendError, choose_gl_backend

    missing, present = ("libkintsugi-no-such-gl.so.9",), ("libc.so.6",)
    assert choose_gl_backend({"MUJOCO_GL": "osmesa"}, {"egl": present}) == "osmesa"  # the user's choice stays
    assert choose_gl_backend({"DISPLAY": ":0"}, {"egl": present}) is None  # a display: MuJoCo's default
    assert choose_gl_backend({}, {"egl": present, "osmesa": present}) == "egl"
    assert choose_gl_backend({}, {"egl": missing, "osmesa": present}) == "osmesa"
    assert choose_gl_backend({"PYOPENGL_PLATFORM": "osmesa"}, {"egl": present, "osmesa": present}) == "osmesa"
    with pytest.raises(GlBackendError, match="MUJOCO_GL=egl"):
        choose_gl_backend({}, {"egl": missing, "osmesa": missing})


def _headless(monkeypatch) -> None:
    """No display and no MUJOCO_GL; set first so that teardown restores the real values (or their absence)."""
    for name in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM"):
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)


def test_headless_eval_without_gl_fails_in_one_line_before_the_work(tmp_path, simulator_present, monkeypatch):
    from kintsugi_sim import gl_backend

    _headless(monkeypatch)
    monkeypatch.setattr(gl_backend, "GL_LIBRARIES", {"egl": ("libkintsugi-no-egl.so",),
                                                     "osmesa": ("libkintsugi-no-osmesa.so",)})
    checkpoint = REPO / "data/vla/v0_s42"
    if not checkpoint.is_dir():
        pytest.skip("shipped V0 checkpoint absent")
    out = tmp_path / "e.parquet"
    _one_error_line(runner.invoke(app, ["policy", "eval", "--checkpoint", str(checkpoint), "--out", str(out)]),
                    "kintsugi policy eval", "MUJOCO_GL", "libegl1")
    assert "MUJOCO_GL" not in os.environ and not out.exists()


def test_headless_machine_gets_egl_set_for_mujoco(monkeypatch):
    from kintsugi_sim import gl_backend
    from kintsugi_sim.commands._gl_backend import ensure_gl_backend

    _headless(monkeypatch)
    monkeypatch.setattr(gl_backend, "GL_LIBRARIES", {"egl": ("libc.so.6",), "osmesa": ("libc.so.6",)})
    assert ensure_gl_backend() == "egl" and os.environ["MUJOCO_GL"] == "egl"
