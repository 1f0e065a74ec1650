"""Rollout media for the report pages: chosen rollouts rendered again and checked against the rows they show.

Every clip is one rollout the shipped tables already record, rendered again from what those tables name:

* ``policy_eval`` — one evaluation attempt of a shipped policy (Protocol B nominal start, Protocol A or G
  frozen state): :func:`~kintsugi_sim.policy.evaluate.evaluate_policy` on that one start with the
  evaluation's seed, in a one-slot env that renders every step
  (:class:`~kintsugi_sim.policy.video.RecordingEnv`; an attempt's row does not depend on its batch).  The
  new row's outcome must equal the shipped table's (start, attempt seed, condition, success, steps,
  termination, warm-up success, failure mode).  Positions are recorded, not compared: a table evaluated
  before a later physics or inference fix gives the same outcome today but not every float (the manifest
  keeps the rerun's and the shipped final cube-to-goal distance);
* ``source_checkpoints`` — a failed source episode of the corpus as its shipped checkpoints (every 10
  control steps), each restored (a verified restore: the state is the snapshot's, by content hash) and
  rendered, shown at 5 frames per second, i.e. at the episode's own speed.  The episode is not driven
  again: its source policy ran before a physics and inference fix, and a rerun today leaves the shipped
  states within ten steps; the checkpoints are what the campaign branched from, so they are what is shown;
* ``continuation`` — one branch trial of the recoverability campaign: the campaign's expert from the
  restored checkpoint with the trial's branch seed (:func:`~kintsugi_sim.campaign.replay_trial`); outcome,
  termination and policy steps must equal the branch-outcome row.

A rollout that does not reproduce its row raises :class:`MediaMismatchError` and nothing is written for it.
Frames are the recorded views (96² for the shipped policies) composed by
:func:`~kintsugi_sim.policy.video.compose_frame` (scene | wrist, banner with the episode clock and the
outcome), written as H.264 MP4 at the 50 Hz control rate (source checkpoints: 5 Hz).  A rollout may also give images
(:class:`ImageSpec`): a frame sheet (eight moments of the rollout) or the frontier strip of a source episode
(its checkpoints around the terminal frontier, each with p̂).

Which rollouts: :func:`select_clips` applies fixed rules to the shipped tables (no choice by hand; the
rules are in each ``_page*`` function); ``data/media/manifest.json`` (:func:`write_manifest`) records each
item's spec, outcome, hashes and the command that renders it again (:func:`specs_from_manifest`).  The
report pages embed the files with :mod:`kintsugi_stats.display.media`, which needs none of this.

One module per topic:

* :mod:`~kintsugi_sim.policy.media.spec` — :class:`ClipSpec`, :class:`ImageSpec` and :class:`Rendered`;
* :mod:`~kintsugi_sim.policy.media.selection` — the selection rules (:func:`select_clips`);
* :mod:`~kintsugi_sim.policy.media.checks` — a rerun against its shipped row (:class:`MediaMismatchError`);
* :mod:`~kintsugi_sim.policy.media.render` — rendering a clip's rollout again (:func:`render_clip`);
* :mod:`~kintsugi_sim.policy.media.images` — frame sheets and frontier strips (PNG);
* :mod:`~kintsugi_sim.policy.media.manifest` — the manifest's entries, writing and reading it;
* :mod:`~kintsugi_sim.policy.media.output` — the files a run writes, and the run (:func:`render_media`).
"""

from kintsugi_sim.policy.media.checks import MediaMismatchError
from kintsugi_sim.policy.media.manifest import specs_from_manifest, write_manifest
from kintsugi_sim.policy.media.output import media_outputs, render_media
from kintsugi_sim.policy.media.render import render_clip
from kintsugi_sim.policy.media.selection import select_clips
from kintsugi_sim.policy.media.spec import ClipSpec, ImageSpec, Rendered

__all__ = ["ClipSpec", "ImageSpec", "MediaMismatchError", "Rendered", "media_outputs", "render_clip",
           "render_media", "select_clips", "specs_from_manifest", "write_manifest"]
