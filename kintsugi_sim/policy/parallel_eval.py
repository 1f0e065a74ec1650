"""Closed-loop evaluation split across local worker processes; the table equals the 1-worker one.

:func:`evaluate_checkpoint_parallel` cuts the job list of :func:`~kintsugi_sim.policy.evaluate.evaluate_policy`
(every (start, attempt) pair, start-major) into the same batches of ``E = min(num_envs, jobs)`` slots
(:meth:`~kintsugi_sim.policy.eval_settings.EvalSettings.batch_count`) that the 1-worker loop runs, and
hands whole batches to ``workers`` spawned processes (:class:`~kintsugi_sim.executors.LocalPoolExecutor`).
Each process loads the policy once, builds one env of ``E`` slots and renders only the slots of the batches
it is given.  The rows come back per batch and are put in batch order, so the table is row for row the one
of the 1-worker run:

* a batch holds the same jobs in the same slots whatever the worker count, so the policy sees the same
  observation batches (bit-identical inference) and the physics runs the same steps;
* every start's reset seed (``reset_seeds(eval_seed, 0, n)``) and every attempt's ``eval_seed`` column
  (a hash of eval seed, start_id and attempt index) depend on the eval seed only;
* an env slot carries nothing from one batch to the next (nominal starts are full resets from the start's
  seed, snapshot starts are full restores).

Every worker runs torch with ``threads`` threads (1, as ``kintsugi policy eval`` does for its 1-worker
path).  Dynamic dispatch (a worker takes the next batch when it finishes one) balances batches that end
early against batches that run to the timeout.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from kintsugi_sim.executors import LocalPoolExecutor
from kintsugi_sim.policy.eval_settings import EvalSettings
from kintsugi_sim.policy.evaluate import EvalResult, EvalStats, StartSet, evaluate_policy, repeated_outcomes
from kintsugi_sim.policy.load import load_any_policy
from kintsugi_stats.validation import check_int_at_least

__all__ = ["evaluate_checkpoint_parallel"]


@dataclass
class _EvalWorkerFactory:
    """Picklable factory of a worker process's evaluator (see :mod:`kintsugi_sim.executors`)."""

    checkpoint: str
    starts: StartSet
    settings: EvalSettings
    n_action_steps: int | None = None
    threads: int = 1

    def __call__(self):
        return _EvalWorker(self)


class _EvalWorker:
    """One process: the loaded policy and one env, reused for every batch it is given."""

    def __init__(self, spec: _EvalWorkerFactory) -> None:
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        import torch

        torch.set_num_threads(int(spec.threads))
        self.policy = load_any_policy(spec.checkpoint)
        if spec.n_action_steps is not None:
            self.policy.config.n_action_steps = int(spec.n_action_steps)
        self.spec = spec
        self.env = None

    def __call__(self, batch: int) -> tuple[pd.DataFrame, EvalStats]:
        if self.env is None:
            self.env = self.spec.settings.make_env(self.spec.starts)
        result = evaluate_policy(self.policy, self.spec.starts, self.spec.settings, batch_indices=[batch],
                                 env=self.env)
        return result.outcomes, result.stats


def evaluate_checkpoint_parallel(checkpoint: str | Path, starts: StartSet, settings: EvalSettings, *, workers: int,
                                 n_action_steps: int | None = None, threads: int = 1,
                                 progress: bool = False) -> EvalResult:
    """Evaluate the policy saved in ``checkpoint`` on ``workers`` processes; same rows as 1 worker.

    Parameters
    ----------
    checkpoint : str or Path
        Policy folder (``pretrained_model/`` or a training ``--out`` folder); each worker loads it.
    starts : StartSet
        Nominal or snapshot starts (sent to every worker).
    settings : EvalSettings
        As in :func:`~kintsugi_sim.policy.evaluate.evaluate_policy`.
    workers : int
        Processes (capped at the number of batches).
    n_action_steps : int, optional
        Override of the policy's executed actions per query (``--n-action-steps``).
    threads : int
        ``torch.set_num_threads`` in each worker.
    progress : bool
        tqdm bar over finished batches.

    Returns
    -------
    EvalResult
        Unlabelled rows in the 1-worker row order; ``stats`` summed over workers except ``total_s``, the wall
        time of the whole call (process start and policy loading included).

    Raises
    ------
    ValueError
        If ``workers`` is below 1.
    """
    workers = check_int_at_least(workers, "workers", 1)
    started = time.perf_counter()
    n_batches = settings.batch_count(starts)
    factory = _EvalWorkerFactory(str(checkpoint), starts, settings, n_action_steps, int(threads))
    parts: dict[int, tuple[pd.DataFrame, EvalStats]] = {}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_batches, desc=f"eval ({min(workers, n_batches)} workers)", unit="batch")
    # one batch in flight per worker: a free worker takes the next batch
    with LocalPoolExecutor(min(workers, max(n_batches, 1)), max_in_flight=1) as pool:
        for index, part in pool.imap_unordered(factory, list(range(n_batches))):
            parts[index] = part
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    stats = EvalStats()
    for _, part_stats in parts.values():
        stats.add(part_stats)
    stats.total_s = time.perf_counter() - started
    outcomes = pd.concat([parts[b][0] for b in range(n_batches)], ignore_index=True)
    # a start's attempts may fall into different batches: count its repeats on the whole table
    stats.repeated_starts, stats.mixed_outcome_starts = repeated_outcomes(outcomes)
    return EvalResult(outcomes=outcomes, stats=stats)
