Signature: 8a477f597d28d172789f06886806bc55
# This file is a cache directory tag created by kintsugi: the partial work units of the running second-expert (PPO s7) branch campaign, committed so that it resumes (docs/horizon_experts.md); removed once its tables are written
# For information see https://bford.info/cachedir/
