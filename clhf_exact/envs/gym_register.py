"""The package's MDPs as Gymnasium environments, and Gymnasium agents as tabular policies (needs ``gymnasium``).

:class:`TabularMDPEnv` is a toy-text-style environment of any :class:`~clhf_exact.mdp.FiniteMDP`: it publishes
``P[s][a]`` as ``(probability, next_state, reward, terminated)`` tuples (one per valid triple, never terminating: the
MDP's absorbing states are self-loops, as in the paper's lake) and ``initial_state_distrib``, samples ``reset`` and
``step`` from them, and truncates after H steps. So :func:`~clhf_exact.envs.toy_text.mdp_from_gymnasium` reads it
back to the same MDP (transition and initial exactly, reward on every valid triple: rewards of triples with
P(s' | s, a) = 0 are not in a ``P`` table and come back as 0), and any Gymnasium agent can be trained on it and its
policy evaluated exactly here (:func:`tabulate_agent`). With costs, ``info["cost"]`` of each step is
c_n(s, a, s') ``(N,)`` (floats; ``info["cost_exact"]`` the integers D·c) and ``info["cumulative_cost"]`` the real
C_{h+1}, so a safe-RL agent can read the constraint; the episode violates iff some C_n > θ_n at the end.

Registered ids (by :func:`register_environments`, called on import of this module):

- ``clhf_exact/FrozenLake-v0``: the paper's 5×5 lake (Section 6.1), H = 50;
  ``gymnasium.make("clhf_exact/FrozenLake-v0", variant="binding")`` for a named variant;
- ``clhf_exact/Lake-v0``: the scalable lakes of :func:`clhf_exact.envs.lakes.lake`, keyword arguments passed on
  (``gymnasium.make("clhf_exact/Lake-v0", size=8, constraints="two_holes", horizon=60)``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import gymnasium
import numpy as np
import numpy.typing as npt
from gymnasium import spaces

from clhf_exact._validation import are_probability_rows, as_index_array, check_mdp
from clhf_exact.costs import Costs
from clhf_exact.envs.toy_text import GymnasiumMDP
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy

NAMESPACE = "clhf_exact"
FROZEN_LAKE_ID = f"{NAMESPACE}/FrozenLake-v0"
LAKE_ID = f"{NAMESPACE}/Lake-v0"


class TabularMDPEnv(gymnasium.Env):
    """A :class:`FiniteMDP` (and optionally its :class:`Costs`) as a Gymnasium toy-text-style environment.

    Observations and actions are ``Discrete(S)`` and ``Discrete(A)`` ints; ``step`` returns
    ``(s', r(s, a, s'), False, truncated, info)`` with ``truncated`` True at step H; ``info`` has ``"prob"``
    (P(s' | s, a)), ``"step"`` (h after the step) and with costs ``"cost"``, ``"cost_exact"``, ``"cumulative_cost"``.
    ``unwrapped.P`` and ``unwrapped.initial_state_distrib`` are the tables :func:`mdp_from_gymnasium` reads, and
    ``unwrapped.mdp`` / ``unwrapped.costs`` / ``unwrapped.horizon`` the objects themselves.
    """

    metadata = {"render_modes": ["ansi"]}

    def __init__(self, mdp: FiniteMDP, costs: Costs | None = None, render_mode: str | None = None):
        check_mdp(mdp)
        if costs is not None:
            if not isinstance(costs, Costs):
                raise TypeError(f"costs: expected None or a clhf_exact.Costs, got {type(costs).__name__}")
            costs.check_compatible(mdp)
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode: expected None or 'ansi', got {render_mode!r}")
        self.mdp, self.costs, self.render_mode = mdp, costs, render_mode
        self.horizon = mdp.horizon
        self.observation_space = spaces.Discrete(mdp.n_states)
        self.action_space = spaces.Discrete(mdp.n_actions)
        self.initial_state_distrib = np.array(mdp.initial)
        self.P = {
            s: {
                a: [
                    (float(mdp.transition[s, a, t]), int(t), float(mdp.reward[s, a, t]), False)
                    for t in np.flatnonzero(mdp.transition[s, a])
                ]
                for a in range(mdp.n_actions)
            }
            for s in range(mdp.n_states)
        }
        self.s, self.h = 0, 0
        self._cumulative: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[int, dict[str, Any]]:
        super().reset(seed=seed)
        self.s = int(self.np_random.choice(self.mdp.n_states, p=self.initial_state_distrib))
        self.h = 0
        if self.costs is not None:
            self._cumulative = np.zeros(self.costs.n_constraints, dtype=np.int64)
        return self.s, {"prob": float(self.initial_state_distrib[self.s]), "step": 0}

    def step(self, action: int | np.integer) -> tuple[int, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"action: expected an int in [0, {self.mdp.n_actions}), got {action!r}")
        if self.h >= self.horizon:
            raise RuntimeError(f"step: the episode ended after H = {self.horizon} steps; call reset()")
        action = int(action)
        row = self.mdp.transition[self.s, action]
        next_state = int(self.np_random.choice(self.mdp.n_states, p=row))
        info: dict[str, Any] = {"prob": float(row[next_state]), "step": self.h + 1}
        if self.costs is not None:
            # None only when step precedes reset, and then the sum fails as it always did.
            self._cumulative = (
                cast(np.ndarray, self._cumulative) + self.costs.integer_values[:, self.s, action, next_state]
            )
            info["cost"] = np.array(self.costs.values[:, self.s, action, next_state])
            info["cost_exact"] = np.array(self.costs.integer_values[:, self.s, action, next_state])
            info["cumulative_cost"] = self._cumulative / self.costs.scale
        reward = float(self.mdp.reward[self.s, action, next_state])
        self.s, self.h = next_state, self.h + 1
        return next_state, reward, False, self.h >= self.horizon, info

    def render(self) -> str | None:
        if self.render_mode == "ansi":
            return f"h = {self.h}, s = {self.s}\n"
        return None


def frozen_lake_env(variant: str = "paper", render_mode: str | None = None, **options: Any) -> TabularMDPEnv:
    """The paper's FrozenLake (or a named variant of :func:`~clhf_exact.envs.frozen_lake.frozen_lake_variant`)."""
    from clhf_exact.envs.frozen_lake import frozen_lake, frozen_lake_variant

    instance = frozen_lake(**options) if variant == "paper" else frozen_lake_variant(variant, **options)
    return TabularMDPEnv(instance.mdp, instance.costs, render_mode=render_mode)


def lake_env(render_mode: str | None = None, **options: Any) -> TabularMDPEnv:
    """A scalable lake of :func:`clhf_exact.envs.lakes.lake` (``size`` and its other keyword arguments)."""
    from clhf_exact.envs.lakes import lake

    options.setdefault("size", 5)
    instance = lake(**options)
    return TabularMDPEnv(instance.mdp, instance.costs, render_mode=render_mode)


def register_environments() -> tuple[str, ...]:
    """Register :data:`FROZEN_LAKE_ID` and :data:`LAKE_ID` with Gymnasium (again: no-op); returns the ids.

    The environments truncate themselves after their H (``max_episode_steps`` is left unset, so a ``horizon`` given
    to ``gymnasium.make`` is the one used); :func:`mdp_from_gymnasium` reads H from ``unwrapped.horizon``.
    """
    entries = ((FROZEN_LAKE_ID, frozen_lake_env), (LAKE_ID, lake_env))
    for env_id, factory in entries:
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"{__name__}:{factory.__name__}")
    return tuple(env_id for env_id, _ in entries)


def tabulate_agent(
    agent: Callable | object,
    mdp: FiniteMDP | GymnasiumMDP,
    *,
    time_dependent: bool = False,
    observations: npt.ArrayLike | None = None,
) -> MarkovPolicy:
    """The Markov policy π_h(a | s) ``(H, S, A)`` of a Gymnasium-compatible agent, for exact evaluation.

    Args:
        agent: a callable ``agent(obs)`` (or ``agent(obs, h)`` with ``time_dependent=True``, h = 0..H-1 the
            0-based step) returning the action probabilities ``(A,)`` or an int action (read as probability 1);
            or an object with a Stable-Baselines3-style ``predict(obs, deterministic=True)`` returning
            ``(action, state)`` (its deterministic action; ``time_dependent`` does not apply); or a callable
            returning such an ``(action, state)`` tuple.
        mdp: the :class:`~clhf_exact.mdp.FiniteMDP` the agent acts in, or what
            :func:`~clhf_exact.envs.toy_text.gymnasium_mdp` returns (then each MDP state is shown to the agent as
            its Gymnasium state, ``.gym_state``: an absorbing copy as the state it copies).
        time_dependent: call the agent once per (h, s) instead of once per s.
        observations: int ``(S,)``, the observation the agent sees in each MDP state; default the state itself
            (or ``.gym_state`` for a :class:`~clhf_exact.envs.toy_text.GymnasiumMDP`).
    """
    if isinstance(mdp, GymnasiumMDP):
        if observations is None:
            observations = mdp.gym_state
        mdp = mdp.mdp
    check_mdp(mdp)
    predict = getattr(agent, "predict", None)
    if callable(predict) and not isinstance(agent, np.ndarray):
        if time_dependent:
            raise ValueError(
                "time_dependent: an agent with predict(obs) sees no step h; pass a callable agent(obs, h) instead"
            )

        def agent(obs, _predict=predict):
            return _predict(obs, deterministic=True)

    if not callable(agent):
        raise TypeError(
            f"agent: expected a callable obs -> action probabilities or an object with predict(obs), "
            f"got {type(agent).__name__}"
        )
    n_states, n_actions, horizon = mdp.n_states, mdp.n_actions, mdp.horizon
    if observations is None:
        observations = np.arange(n_states)
    observations = as_index_array("observations", observations, ndim=1)
    if observations.shape != (n_states,):
        raise ValueError(f"observations: expected shape (S,) = ({n_states},), got {observations.shape}")
    steps = range(horizon) if time_dependent else (None,)
    probs = np.empty((len(steps), n_states, n_actions))
    for i, h in enumerate(steps):
        for s in range(n_states):
            obs = int(observations[s])
            probs[i, s] = _agent_row(agent(obs) if h is None else agent(obs, h), n_actions, obs, h)
    if not time_dependent:
        probs = np.broadcast_to(probs, (horizon, n_states, n_actions))
    return MarkovPolicy(probs)


def _agent_row(output, n_actions: int, obs: int, h) -> np.ndarray:
    where = f"agent({obs}{'' if h is None else f', {h}'})"
    if isinstance(output, tuple) and len(output) == 2:
        # Stable-Baselines3's predict: (action, recurrent state); the action may be a 0-d or 1-element array.
        output = output[0]
        if isinstance(output, np.ndarray) and output.size == 1 and output.dtype.kind in "iu":
            output = output.reshape(-1)[0]
    if isinstance(output, (int, np.integer)) and not isinstance(output, (bool, np.bool_)):
        if not 0 <= output < n_actions:
            raise ValueError(f"{where}: expected an action in [0, {n_actions}), got {output}")
        return np.eye(n_actions)[int(output)]
    row = np.asarray(output, dtype=np.float64) if np.asarray(output).dtype.kind in "iuf" else None
    if row is None or row.shape != (n_actions,) or not are_probability_rows(row):
        raise ValueError(
            f"{where}: expected action probabilities (A,) = ({n_actions},) summing to 1, or an int "
            f"action, got {output!r}"
        )
    return row


register_environments()
