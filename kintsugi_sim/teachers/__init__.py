"""PPO privileged teachers: configuration, DAgger warm start, rsl-rl training, nominal evaluation, audit.

Modules: :mod:`~kintsugi_sim.teachers.config` (plain dataclass configs and factories),
:mod:`~kintsugi_sim.teachers.vecenv` (the training ``VecEnv``), :mod:`~kintsugi_sim.teachers.imitation`
(behaviour cloning / DAgger from the scripted expert), :mod:`~kintsugi_sim.teachers.train` (the
``OnPolicyRunner`` loop), :mod:`~kintsugi_sim.teachers.evaluate` (canonical nominal evaluation) and
:mod:`~kintsugi_sim.teachers.audit` (teacher-dependence audit).  Nothing here is imported at package import
time, so ``import kintsugi_sim.teachers`` stays free of torch.
"""
