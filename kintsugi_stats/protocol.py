"""The measurement protocol's constants, each written once (paper Sec. III-IV).

Function defaults, config dataclasses and the task's native episode budget refer to these names, so a
protocol constant changes in one place.  Steps are control steps of the 50 Hz task (0.02 s each); trials
and attempts are continuations from one saved state.  This module imports nothing.
"""

__all__ = [
    "TAU",
    "TAUS",
    "LADDER_BUDGETS",
    "FIRST_STAGE_TRIALS",
    "HORIZON",
    "EPISODE_STEPS",
    "WARMUP_STEPS",
    "PROTOCOL_A_ATTEMPTS",
    "PROTOCOL_G_ATTEMPTS",
    "PROTOCOL_G_CALIBRATION_TRIALS",
    "STATES_PER_BIN",
    "AUDIT_ATTEMPTS",
    "RECORD_ATTEMPTS",
    "TRAINING_SEEDS",
    "IMAGE_SIZE",
    "CHECKPOINT_EVERY",
]

#: Recoverability threshold τ (a probability in (0, 1)): a state counts as recoverable when its recovery
#: probability lies above τ.
TAU = 0.2
#: The thresholds the paper reports side by side (probabilities), the default :data:`TAU` among them.
TAUS = (0.1, TAU, 0.5)

#: Cumulative trials per state after each stage of the adaptive ladder (trials): 5, then up to 15,
#: then up to 30 for states whose threshold status is still unresolved.
LADDER_BUDGETS = (5, 15, 30)
#: Trials every measured state gets unconditionally: the ladder's first stage (trials).
FIRST_STAGE_TRIALS = LADDER_BUDGETS[0]

#: Snapshot period k of a source rollout (control steps): a running episode is saved at steps 0, k, 2k, …
CHECKPOINT_EVERY = 10

#: Continuation horizon H: the most policy steps one continuation runs after the warm-up (control steps).
HORIZON = 240
#: Native episode budget of the task (control steps; 250 = 5 s at 50 Hz).  A continuation from a snapshot
#: at episode step t runs at most ``min(HORIZON, EPISODE_STEPS - t)`` policy steps.
EPISODE_STEPS = 250
#: Steps the actor takes right after a restore, with the episode clock held (control steps); a success
#: during them is recorded as ``warmup_success`` with zero recovery time.
WARMUP_STEPS = 5

#: Fresh attempts of an evaluated policy per frozen Protocol A state (attempts).
PROTOCOL_A_ATTEMPTS = 5
#: Fresh attempts of an evaluated policy per frozen Protocol G state (attempts).
PROTOCOL_G_ATTEMPTS = 5
#: Teacher continuations per Protocol G pool candidate that calibrate its difficulty (trials, one stage).
PROTOCOL_G_CALIBRATION_TRIALS = 15
#: States per difficulty bin (hard, medium, easy) of a frozen Protocol A or Protocol G set (states).
STATES_PER_BIN = 30

#: Attempts per saved off-nominal state and expert in the teacher-dependence audit (attempts).
AUDIT_ATTEMPTS = 5
#: Tries per recovery start until one succeeds when recording recovery demonstrations (attempts).
RECORD_ATTEMPTS = 3

#: Training seeds of every trained model, in the order the paper lists them: the three PPO teachers, the
#: three nominal-only V0 policies and the three runs of each recovery variant.
TRAINING_SEEDS = (42, 1234, 2026)

#: Height = width of both camera views (scene and wrist) of every recorded demonstration dataset and every
#: evaluated visuomotor policy of the downstream campaign (pixels).
IMAGE_SIZE = 96
