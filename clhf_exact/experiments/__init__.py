"""The paper's experiments (Section 6), run on the exact engine.

Section 6.1's pipeline on any finite problem ``(mdp, costs, delta)``:

- :mod:`~clhf_exact.experiments.pipeline`: one point (demonstrations → learned constraint → CCPG/ICRL → exact
  evaluation) on a :class:`~clhf_exact.experiments.pipeline.Problem`;
- :mod:`~clhf_exact.experiments.plan`: problems × seeds × sizes × methods as a resumable sweep, Figures 3 and 4 and the
  summary (``clhf-exact frozenlake``);
- :mod:`~clhf_exact.experiments.frozen_lake`: the paper's FrozenLake variants, one configuration of it.

Sections 6.2–6.3 on Safety-Gymnasium (``clhf-exact safety-gym``, :mod:`~clhf_exact.experiments.safety_gym_cli`):

- :mod:`~clhf_exact.experiments.safety_gym`: demonstrations and the neural cost learner on SafetyPointGoal1/2;
- :mod:`~clhf_exact.experiments.safety_gym_ccpg`: one run of CCPG with PPO (Figure 5), true or learned cost;
- :mod:`~clhf_exact.experiments.safety_gym_figure5`: its seeds × costs experiment, results, summary and figure.

Smaller experiments: :mod:`~clhf_exact.experiments.coverage` (Theorem 1's two sides on repeated datasets) and
:mod:`~clhf_exact.experiments.data_size` (a data-size sweep's point). :mod:`~clhf_exact.experiments.reporting` holds
the summary helpers they share.
"""
