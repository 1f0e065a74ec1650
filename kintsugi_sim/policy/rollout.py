"""A visuomotor policy as a source policy of :func:`kintsugi_sim.rollouts.run_source_rollouts`.

The source-rollout loop hands a policy the privileged observation only; a visuomotor policy needs the two
views, so the adapter is bound to the env it creates (:meth:`VisuomotorSourcePolicy.env_factory`) and
renders the running slots itself when their chunk queue is empty.  The privileged observation it receives
is ignored.  Use::

    source = VisuomotorSourcePolicy(policy, image_size=96)
    run_source_rollouts(source.factory, RolloutSettings(...), env_factory=source.env_factory)
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from kintsugi_sim.disturbances import DisturbedEnv
from kintsugi_sim.policy.checkpoint import load_policy
from kintsugi_sim.policy.evaluate import _observation
from kintsugi_sim.policy.inference import predict_chunks
from kintsugi_sim.rollout_settings import RolloutSettings
from kintsugi_sim.rollouts import run_source_rollouts
from kintsugi_stats.layout import DatasetLayout, PolicyFolder

__all__ = ["VisuomotorSourcePolicy", "policy_source_rollouts"]


class VisuomotorSourcePolicy:
    """Per-slot chunk queues over a lerobot policy; ``expert_id`` names the policy and its weights.

    Parameters
    ----------
    policy : lerobot PreTrainedPolicy
        With ``predict_action_chunk`` and ``config.n_action_steps``.
    image_size : int
        Render size of both views (the training dataset's).
    policy_id : str, optional
        Recorded ``policy_id`` (default ``"<type>(<weights digest>)"``).
    """

    def __init__(self, policy, image_size: int, policy_id: str | None = None) -> None:
        import torch

        self.policy = policy.eval()
        self.image_size = int(image_size)
        self.n_exec = int(policy.config.n_action_steps)
        digest = hashlib.sha256()
        for tensor in policy.state_dict().values():
            digest.update(tensor.detach().cpu().numpy().tobytes())
        self.expert_id = policy_id or f"{policy.config.type}({digest.hexdigest()[:12]})"
        self._torch = torch
        self.env = None
        self._queues: list[list] = []

    def env_factory(self, num_envs: int, seed: int = 0, condition=None):
        """Build the env this policy renders from (the ``env_factory`` of ``run_source_rollouts``)."""
        from kintsugi_sim.task.env import make_env

        self.env = make_env(num_envs, seed=seed, condition=condition, render_size=self.image_size)
        self._queues = [[] for _ in range(num_envs)]
        return self.env

    def factory(self, num_envs: int) -> VisuomotorSourcePolicy:
        """The ``policy_factory`` of ``run_source_rollouts`` (returns this bound adapter)."""
        if self.env is None or self.env.num_envs != num_envs:
            raise RuntimeError("call env_factory(num_envs) first (pass it as run_source_rollouts' env_factory)")
        return self

    def reset(self, slots: np.ndarray, seeds: np.ndarray) -> None:
        """Empty the chunk queues of ``slots`` (new attempts); the policy is deterministic, seeds are unused."""
        for slot in np.asarray(slots).reshape(-1):
            self._queues[int(slot)] = []

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, 7) for the env's running slots (rows of finished slots are zero)."""
        env, torch = self.env, self._torch
        live = np.flatnonzero(~env.done)
        need = np.array([s for s in live if not self._queues[s]], dtype=np.int64)
        if need.size:
            with torch.inference_mode():
                chunk = predict_chunks(self.policy, _observation(env, need, torch))
            chunk = chunk[:, : self.n_exec].cpu().numpy().astype(np.float64)
            for k, s in enumerate(need):
                self._queues[s] = list(chunk[k])
        actions = np.zeros((env.num_envs, 7))
        for s in live:
            actions[s] = self._queues[s].pop(0)
        return actions


def policy_source_rollouts(checkpoint, settings: RolloutSettings, *, image_size: int | None = None,
                           progress: bool = False, disturbances=None, source_tag: str | None = None):
    """Source rollouts of a saved visuomotor policy (episodes, traces, snapshots every ``checkpoint_every``).

    Parameters
    ----------
    checkpoint : path-like
        The policy folder (``pretrained_model/`` or a training ``--out`` folder).
    settings : RolloutSettings
        Batches, slots, campaign seed, snapshot period and which snapshots to keep.
    image_size : int, optional
        View size in pixels; default the training dataset's (read from the training manifest beside the
        folder).
    progress : bool
        Show a tqdm bar over batches.
    disturbances : DisturbanceSchedule, optional
        Run the rollouts under Protocol B's disturbance schedule (:mod:`kintsugi_sim.disturbances`).
    source_tag : str, optional
        Head of the episode IDs (default from the policy ID).

    Returns
    -------
    kintsugi_sim.rollouts.SourceRollouts
    """
    import torch

    torch.set_num_threads(1)
    checkpoint = Path(checkpoint)
    policy = load_policy(checkpoint)
    if image_size is None:
        for folder in (checkpoint, checkpoint.parent):
            manifest_path = PolicyFolder(folder).training_manifest
            if manifest_path.is_file():
                manifest = json.loads(manifest_path.read_text())
                root = Path(manifest["dataset"].split(",")[0])
                info = json.loads(DatasetLayout(root).info.read_text())
                image_size = int(info["features"]["observation.images.scene"]["shape"][0])
                break
        else:
            raise ValueError(f"{checkpoint}: no {PolicyFolder.MANIFEST_NAME} to read the image size from; "
                             "pass image_size")
    source = VisuomotorSourcePolicy(policy, image_size=image_size)

    def env_factory(n: int):
        env = source.env_factory(n, seed=settings.campaign_seed)
        if disturbances is None:
            return env

        return DisturbedEnv(env, disturbances)

    return run_source_rollouts(source.factory, settings, progress=progress, env_factory=env_factory,
                               source_tag=source_tag)
