"""Algorithm 1 (CCPG): exact twin gradients and convergence, sampled CCPG's exact evaluation, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from clhf_exact.costs import Costs
from clhf_exact.engine.augmented import build_layered_mdp
from clhf_exact.engine.evaluation import expected_return, return_values, violation_probability
from clhf_exact.engine.gradients import (
    _torch_forward,
    augmented_expected_return_gradient,
    augmented_violation_probability_gradient,
)
from clhf_exact.envs.frozen_lake import frozen_lake_variant
from clhf_exact.learning.ccpg import ccpg, ccpg_exact, dual_step, softplus
from clhf_exact.learning.ppo import generalised_advantages
from clhf_exact.policy import AugmentedPolicy
from clhf_exact.testing.random import random_problem


@pytest.mark.parametrize("collapse", [True, False])
def test_lagrangian_gradient_matches_autograd(collapse):
    rng = np.random.default_rng(3)
    for _ in range(8):
        mdp, costs = random_problem(rng)
        layered = build_layered_mdp(mdp, costs, collapse=collapse)
        logits = [rng.normal(size=(n, mdp.n_actions)) for n in layered.layer_sizes[:-1]]
        lam = 2.5
        parameters = [torch.tensor(table, requires_grad=True) for table in logits]
        probability, value = _torch_forward(layered, lambda h, p=parameters: torch.softmax(p[h], dim=-1))
        (value - lam * probability).backward()
        formula = [
            r - lam * p
            for r, p in zip(
                augmented_expected_return_gradient(layered, logits),
                augmented_violation_probability_gradient(layered, logits),
            )
        ]
        for got, expected in zip(formula, parameters):
            np.testing.assert_allclose(got, expected.grad.numpy(), atol=1e-10)
        policy = AugmentedPolicy.from_logits(layered, logits)
        _, values = return_values(layered, policy)
        assert float(layered.initial @ values[0]) == pytest.approx(expected_return(mdp, policy), abs=1e-10)


def test_exact_twin_reaches_lp_optimum_on_small_frozen_lake():
    instance = frozen_lake_variant("binding", horizon=16)
    result = ccpg_exact(instance.mdp, instance.costs, 0.05, iterations=300, learning_rate=0.5, dual_learning_rate=20.0)
    assert result.status == "feasible"
    assert result.relative_gap <= 0.02
    assert result.violation_probability <= 0.05 + 1e-12
    assert result.violation_probability == pytest.approx(
        violation_probability(instance.mdp, result.policy, instance.costs), abs=1e-12
    )
    assert result.value == pytest.approx(expected_return(instance.mdp, result.policy), abs=1e-9)
    assert result.history["value"].shape == (301,)
    assert not result.history["value"].flags.writeable
    # The constraint binds here: the unconstrained optimum is 2.4846 > the C-CMDP optimum.
    assert result.optimum == pytest.approx(2.1088585535, abs=1e-8)


def test_monitored_violation_is_the_exact_violation_under_the_monitor():
    instance = frozen_lake_variant("binding", horizon=16)
    mdp, costs = instance.mdp, instance.costs
    # H = 16: the true constraint allows one danger step, the stricter one none. Optimising a stricter threshold while watching the true one: two independent evaluations per iterate.
    strict = Costs(costs.values, costs.thresholds - 0.2)
    result = ccpg_exact(mdp, strict, 0.2, iterations=5, learning_rate=0.5, dual_learning_rate=5.0, true_costs=costs)
    monitored = result.history["true_violation"]
    assert monitored.shape == (6,)
    assert np.all(monitored <= result.history["violation_probability"] + 1e-12)
    assert violation_probability(mdp, result.policy, costs) in set(monitored)
    same = ccpg_exact(mdp, costs, 0.2, iterations=3, learning_rate=0.5, dual_learning_rate=5.0, true_costs=costs)
    np.testing.assert_allclose(same.history["true_violation"], same.history["violation_probability"], atol=1e-12)
    sampled = ccpg(mdp, strict, 0.2, iterations=2, batch_episodes=8, hidden=8, eval_every=1, true_costs=costs)
    assert sampled.history["true_violation"].shape == (3,)
    assert np.all(sampled.history["true_violation"] <= sampled.history["violation_probability"] + 1e-12)
    with pytest.raises(ValueError, match="true_costs"):
        ccpg_exact(mdp, costs, 0.2, iterations=1, learning_rate=0.5, dual_learning_rate=5.0, true_costs="true")


@pytest.mark.parametrize("ppo, advantage", [(False, "gae"), (True, "gae"), (True, "critic")])
def test_sampled_ccpg_exact_evaluation(ppo, advantage):
    rng = np.random.default_rng(0)
    mdp, costs = random_problem(rng, max_states=3, max_actions=2, max_horizon=4, max_constraints=2)
    result = ccpg(
        mdp, costs, 0.3, iterations=4, batch_episodes=16, hidden=8, seed=1, ppo=ppo, eval_every=2, advantage=advantage
    )
    assert result.episodes == 64
    assert result.violation_probability == pytest.approx(violation_probability(mdp, result.policy, costs), abs=1e-12)
    assert result.value == pytest.approx(expected_return(mdp, result.policy), abs=1e-12)
    assert list(result.history["iteration"]) == [0, 2, 4]
    assert result.history["sampled_return"].shape == (4,)
    assert np.all(np.diff(result.history["wall_time"]) >= 0)
    again = ccpg(
        mdp, costs, 0.3, iterations=4, batch_episodes=16, hidden=8, seed=1, ppo=ppo, eval_every=2, advantage=advantage
    )
    np.testing.assert_array_equal(again.history["sampled_return"], result.history["sampled_return"])


#: Exact evaluations of sampled CCPG on the binding FrozenLake (H = 8), seed 1, 3 iterations × 8 episodes, recorded
#: with the PPO loop and the sampler as they were before ``ppo_update`` and ``clhf_exact.engine.sampling`` were shared (bit
#: for bit the same on the machine that recorded them; the tolerance only allows for another BLAS).
BEFORE_SHARING = {
    True: {
        "value": [0.023527552475523593, 0.023439491726125132, 0.023349408624720118, 0.023258859630541952],
        "violation_probability": [0.3541977976633126, 0.35336795559682865, 0.3527432488679739, 0.35272977667954536],
        "multiplier": [0.6931471805599453, 5.255233798151743, 13.208240829866593],
    },
    False: {
        "value": [0.023527552475523593, 0.023488157736458307, 0.02347716417423983, 0.023470600961312635],
        "violation_probability": [0.3541977976633126, 0.3539178373044734, 0.35381757705392514, 0.3536278681841792],
        "multiplier": [0.6931471805599453, 5.255233798151743, 10.721311378486668],
    },
}


@pytest.mark.parametrize("ppo", [True, False])
def test_shared_ppo_update_and_sampler_keep_the_numbers(ppo):
    lake = frozen_lake_variant("binding", horizon=8)
    result = ccpg(
        lake.mdp,
        lake.costs,
        lake.delta,
        iterations=3,
        batch_episodes=8,
        seed=1,
        ppo=ppo,
        eval_every=1,
        critic_steps=2,
        ppo_epochs=2,
        minibatches=3,
    )
    for name, values in BEFORE_SHARING[ppo].items():
        np.testing.assert_allclose(result.history[name], values, rtol=1e-6, err_msg=name)


def test_dual_step_raises_lambda_iff_violation_exceeds_delta():
    # Line 17 at η = 0: softplus'(0) = 1/2.
    up = dual_step(0.0, 0.5, 0.1, 2.0)
    assert up == pytest.approx(2.0 * (0.5 - 0.1) * 0.5)
    assert softplus(up) > softplus(0.0) > softplus(dual_step(0.0, 0.0, 0.1, 2.0))
    assert dual_step(0.0, 0.1, 0.1, 2.0) == 0.0


def test_generalised_advantages_limits():
    rng = np.random.default_rng(5)
    rewards, values, terminal = rng.normal(size=(6, 7)), rng.normal(size=(6, 7)), rng.normal(size=6)
    to_go = np.cumsum(rewards[:, ::-1], axis=1)[:, ::-1]
    # gae = 1 telescopes to the Monte Carlo return-to-go (plus the terminal value) minus the baseline.
    np.testing.assert_allclose(
        generalised_advantages(rewards, values, terminal, 1.0), to_go + terminal[:, None] - values, atol=1e-12
    )
    # gae = 0 is the one-step temporal difference.
    next_values = np.concatenate([values[:, 1:], terminal[:, None]], axis=1)
    np.testing.assert_allclose(
        generalised_advantages(rewards, values, terminal, 0.0), rewards + next_values - values, atol=1e-12
    )
    # Any gae: A_h = δ_h + gae · A_{h+1}, checked at every h.
    gae = 0.7
    got = generalised_advantages(rewards, values, terminal, gae)
    errors = rewards + next_values - values
    np.testing.assert_allclose(got[:, :-1], errors[:, :-1] + gae * got[:, 1:], atol=1e-12)
    np.testing.assert_allclose(got[:, -1], errors[:, -1], atol=1e-12)


def test_bad_input():
    instance = frozen_lake_variant("binding", horizon=4)
    mdp, costs = instance.mdp, instance.costs
    with pytest.raises(ValueError, match="delta"):
        ccpg_exact(mdp, costs, 1.5, iterations=1, learning_rate=1.0, dual_learning_rate=1.0)
    with pytest.raises(ValueError, match="iterations"):
        ccpg_exact(mdp, costs, 0.1, iterations=0, learning_rate=1.0, dual_learning_rate=1.0)
    with pytest.raises(ValueError, match="learning_rate"):
        ccpg_exact(mdp, costs, 0.1, iterations=1, learning_rate=-1.0, dual_learning_rate=1.0)
    with pytest.raises(ValueError, match="seed"):
        ccpg_exact(mdp, costs, 0.1, iterations=1, learning_rate=1.0, dual_learning_rate=1.0, seed=1.5)
    with pytest.raises(ValueError, match="layered"):
        ccpg_exact(mdp, costs, 0.1, iterations=1, learning_rate=1.0, dual_learning_rate=1.0, layered="x")
    # A non-MDP where an MDP is expected is the wrong kind of object, a TypeError.
    with pytest.raises(TypeError, match="mdp: expected a clhf_exact.FiniteMDP"):
        ccpg_exact("not an mdp", costs, 0.1, iterations=1, learning_rate=1.0, dual_learning_rate=1.0)
    with pytest.raises(ValueError, match="batch_episodes"):
        ccpg(mdp, costs, 0.1, iterations=1, batch_episodes=1)
    with pytest.raises(ValueError, match="ppo"):
        ccpg(mdp, costs, 0.1, iterations=1, batch_episodes=4, ppo="yes")
    with pytest.raises(ValueError, match="entropy"):
        ccpg(mdp, costs, 0.1, iterations=1, batch_episodes=4, entropy=-1.0)
    with pytest.raises(ValueError, match="advantage"):
        ccpg(mdp, costs, 0.1, iterations=1, batch_episodes=4, advantage="td")
    with pytest.raises(ValueError, match="gae"):
        ccpg(mdp, costs, 0.1, iterations=1, batch_episodes=4, gae=1.5)
    with pytest.raises(ValueError, match="minibatches"):
        ccpg(mdp, costs, 0.1, iterations=1, batch_episodes=4, minibatches=0)


def test_an_instance_carrying_its_mdp_is_read_as_that_mdp():
    """``check_mdp(carried=True)``: ccpg accepts an environment instance with ``.mdp`` (documented), nothing else."""
    instance = frozen_lake_variant("binding", horizon=4)
    carried = ccpg_exact(instance, instance.costs, 0.1, iterations=2, learning_rate=1.0, dual_learning_rate=1.0)
    direct = ccpg_exact(instance.mdp, instance.costs, 0.1, iterations=2, learning_rate=1.0, dual_learning_rate=1.0)
    assert (carried.value, carried.violation_probability) == (direct.value, direct.violation_probability)

    class Wrapper:
        mdp = "not an mdp"

    with pytest.raises(TypeError, match="mdp: expected a clhf_exact.FiniteMDP, got .*Wrapper"):
        ccpg_exact(Wrapper(), instance.costs, 0.1, iterations=1, learning_rate=1.0, dual_learning_rate=1.0)
