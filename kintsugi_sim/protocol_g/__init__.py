"""Protocol G (paper Sec. IV-D): shifted clutter–physics candidate pool, calibration, frozen set, evaluation.

* :mod:`~kintsugi_sim.protocol_g.schedule` — the seeds of every stage, one root per stage;
* :mod:`~kintsugi_sim.protocol_g.perturb` — cube XY / yaw perturbations of a saved state;
* :mod:`~kintsugi_sim.protocol_g.pool` — teacher candidate collection (16 envs × 160 steps, snapshots
  every 20 steps, two perturbations each);
* :mod:`~kintsugi_sim.protocol_g.measure` — calibration and frozen-set evaluation through the branch
  engine, nominal-start episodes, ``eval_outcomes`` rows.

The frozen-set selection itself is a pure function of calibration counts: :mod:`kintsugi_stats.frozen_set`.
"""
