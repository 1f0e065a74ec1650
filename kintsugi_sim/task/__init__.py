"""The lift-and-transport task: scene, batched env, observations, rewards, terminations, conditions, snapshots."""
