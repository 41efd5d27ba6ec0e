# Hyperparameter ranges of the paper's repetitions, for `python -m sb3_meta.experiments.paper
# --sample-hyperparameters` (format: sb3_meta/experiments/hyperparameters.py). Appendix C: each repetition
# "uniformly [samples] hyper-parameters from predefined ranges"; the ranges are those of Appendix B
# (shared/design/algorithms.md). Every entry not listed keeps the value of the budget (--budget).
#
# Appendix B entries not sampled here: parallel samplers 40-128 (how the 500 steps per task are spread over
# sub-envs, fixed at 4 per task); inner gradient steps 1-20 (the paper's experiments take one); the inner and
# meta algorithms PPO / VPG / CPI (the experiments: VPG inner, PPO meta; CPI is not implemented); the single
# values (alpha 0.01, beta 1e-3, clip 0.2, GAE lambda 0.997, entropy 1e-3) stay the budget's.

maml: &maml
  gamma: [0.95, 1.0]         # paper: 0-1 "tunable"; ours: its top, where a goal 20 steps ahead still counts
  max_grad_norm: [0.9, 1.0]  # paper: 0.9-1.0
  meta_steps: [1, 20]        # paper: meta gradient steps 1-20 (PPO meta-update)

emaml:                       # as MAML but one meta step: E-MAML's term is refused with meta_steps > 1 (EMAML
  gamma: [0.95, 1.0]         # docstring; the term would need an importance weight in later epochs); lambda
  max_grad_norm: [0.9, 1.0]  # (exploration_weight) has no range in the paper and keeps the budget's

rl2: &rl2
  gamma: [0.95, 1.0]         # as MAML's; a trial's return runs across its 5 episodes
  max_grad_norm: [0.9, 1.0]  # paper: 0.9-1.0
  n_epochs: [1, 20]          # paper: meta gradient steps 1-20 (PPO epochs; each one costs another pass)

erl2:
  <<: *rl2
