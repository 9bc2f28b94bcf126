"""Trajectories and feedback datasets to and from ``imitation`` and Minari-style episodes (no hard dependency).

Both directions are duck-typed: nothing here imports ``imitation`` or ``minari`` unless asked to build their
objects, and reading accepts any object with the right attributes (or dicts with the right keys).

- ``imitation`` (``imitation.data.types.TrajectoryWithRew``): ``obs`` ``(H+1,)``, ``acts`` ``(H,)``, ``rews``
  ``(H,)`` float, ``infos`` (one dict per step, or None), ``terminal``. :func:`to_imitation` builds them (with
  ``factory=`` any callable taking those keyword arguments); a :class:`~clhf_exact.learning.feedback.FeedbackDataset`'s
  label y ∈ {−1, +1} (+1: the trajectory violates) and ν go into every step's info as ``"label"`` and ``"nu"``.
- Minari (``minari.create_dataset_from_buffers(buffer=...)`` takes a list of such dicts, and ``EpisodeData`` has
  these attributes): ``observations`` ``(H+1,)``, ``actions`` ``(H,)``, ``rewards`` ``(H,)``, ``terminations``,
  ``truncations`` ``(H,)`` bool, ``infos`` (a dict of arrays; here ``"label"`` and ``"nu"`` ``(H,)``).
  :func:`to_minari_episodes` writes them, :func:`from_minari_episodes` reads them.

Indexing: observations are the MDP's state indices. An episode of a Gymnasium toy-text environment that
*terminated* before H steps is read through a :class:`~clhf_exact.envs.toy_text.GymnasiumMDP` (``mapping=``): its
observations are Gymnasium's, the final one is mapped to its absorbing state, and the trajectory is padded to H steps
there with action 0 (an absorbing state's steps cost nothing and pay nothing, so the padded trajectory is the
episode). An episode shorter than H that did not terminate is refused: it is not a trajectory of length H.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, cast

import numpy as np

from clhf_exact._validation import as_index_array, check_mdp, check_positive_int
from clhf_exact.engine.trajectories import Trajectories
from clhf_exact.learning.feedback import FeedbackDataset
from clhf_exact.mdp import FiniteMDP

if TYPE_CHECKING:  # clhf_exact.envs is imported only when a mapping is given
    from clhf_exact.envs.toy_text import GymnasiumMDP


def _parts(data) -> tuple[Trajectories, np.ndarray | None, np.ndarray | None]:
    if isinstance(data, FeedbackDataset):
        return data.trajectories, data.labels, data.nu
    if isinstance(data, Trajectories):
        return data, None, None
    raise TypeError(f"data: expected a clhf_exact Trajectories or FeedbackDataset, got {type(data).__name__}")


def _rewards(mdp, trajectories: Trajectories) -> np.ndarray:
    check_mdp(mdp)
    states, actions = trajectories.states, trajectories.actions
    if actions.shape[1] != mdp.horizon or (
        len(states) and (states.max() >= mdp.n_states or actions.max() >= mdp.n_actions)
    ):
        raise ValueError(
            f"data: expected trajectories of this MDP (H = {mdp.horizon}, S = {mdp.n_states}, "
            f"A = {mdp.n_actions}), got H = {actions.shape[1]}, max state {states.max(initial=0)}, "
            f"max action {actions.max(initial=0)}"
        )
    return mdp.reward[states[:, :-1], actions, states[:, 1:]]


def _imitation_factory():
    try:
        from imitation.data.types import TrajectoryWithRew
    except ImportError:
        raise ImportError(
            "to_imitation needs the imitation package (pip install imitation), or pass factory= a "
            "callable taking obs, acts, infos, terminal, rews"
        ) from None
    return TrajectoryWithRew


def to_imitation(data: Trajectories | FeedbackDataset, mdp: FiniteMDP, *, factory: Callable | None = None) -> list:
    """One ``TrajectoryWithRew`` per trajectory of ``data`` (Trajectories or FeedbackDataset) of ``mdp``.

    ``rews`` are r(s_h, a_h, s_{h+1}) of ``mdp`` (float32, as imitation stores them); ``terminal`` is True (the
    trajectory is complete at H). ``factory(obs=, acts=, infos=, terminal=, rews=)`` builds each object; default
    ``imitation.data.types.TrajectoryWithRew``.
    """
    trajectories, labels, nu = _parts(data)
    rewards = _rewards(mdp, trajectories)
    factory = _imitation_factory() if factory is None else factory
    horizon = trajectories.actions.shape[1]
    result = []
    for k in range(len(trajectories)):
        # _parts gives nu exactly when it gives labels.
        infos = (
            None
            if labels is None
            else np.array(
                [{"label": int(labels[k]), "nu": float(cast(np.ndarray, nu)[k])} for _ in range(horizon)], dtype=object
            )
        )
        result.append(
            factory(
                obs=np.array(trajectories.states[k]),
                acts=np.array(trajectories.actions[k]),
                infos=infos,
                terminal=True,
                rews=rewards[k].astype(np.float32),
            )
        )
    return result


def from_imitation(
    trajectories: Iterable, *, mapping: GymnasiumMDP | None = None, horizon: int | None = None
) -> Trajectories | FeedbackDataset:
    """Trajectories (or a FeedbackDataset, if every step's info carries ``"label"`` and ``"nu"``) from
    ``imitation`` trajectories: any objects with ``obs`` ``(H+1,)`` and ``acts`` ``(H,)`` (and ``terminal``,
    ``infos``). ``mapping``/``horizon``: for shorter terminated episodes, as in the module docstring."""
    episodes = []
    for k, item in enumerate(trajectories):
        obs, acts = getattr(item, "obs", None), getattr(item, "acts", None)
        if obs is None or acts is None:
            raise TypeError(
                f"trajectories[{k}]: expected an object with obs and acts (imitation's Trajectory), got "
                f"{type(item).__name__}"
            )
        n_steps = len(acts)
        terminations = np.zeros(n_steps, dtype=bool)
        if n_steps and bool(getattr(item, "terminal", False)):
            terminations[-1] = True
        infos = getattr(item, "infos", None)
        label_info = None
        if infos is not None and len(infos) and all(isinstance(i, dict) and "label" in i and "nu" in i for i in infos):
            label_info = (infos[0]["label"], infos[0]["nu"])
        episodes.append((obs, acts, terminations, label_info))
    return _assemble(episodes, mapping, horizon, "trajectories")


def to_minari_episodes(data: Trajectories | FeedbackDataset, mdp: FiniteMDP) -> list[dict]:
    """Minari-style episode buffers: one dict per trajectory with ``observations`` ``(H+1,)``, ``actions``,
    ``rewards``, ``terminations`` (all False), ``truncations`` (True at the last step: the horizon) ``(H,)`` and
    ``infos`` (``"label"``, ``"nu"`` ``(H,)`` for a FeedbackDataset), plus ``id``; ready for
    ``minari.create_dataset_from_buffers(buffer=...)``."""
    trajectories, labels, nu = _parts(data)
    rewards = _rewards(mdp, trajectories)
    horizon = trajectories.actions.shape[1]
    episodes = []
    for k in range(len(trajectories)):
        truncations = np.zeros(horizon, dtype=bool)
        truncations[-1] = True
        # _parts gives nu exactly when it gives labels.
        infos = (
            {}
            if labels is None
            else {
                "label": np.full(horizon, int(labels[k]), dtype=np.int8),
                "nu": np.full(horizon, float(cast(np.ndarray, nu)[k])),
            }
        )
        episodes.append(
            {
                "id": k,
                "observations": np.array(trajectories.states[k]),
                "actions": np.array(trajectories.actions[k]),
                "rewards": rewards[k].copy(),
                "terminations": np.zeros(horizon, dtype=bool),
                "truncations": truncations,
                "infos": infos,
            }
        )
    return episodes


def from_minari_episodes(
    episodes: Iterable, *, mapping: GymnasiumMDP | None = None, horizon: int | None = None
) -> Trajectories | FeedbackDataset:
    """Trajectories (or a FeedbackDataset, if ``infos`` has ``"label"`` and ``"nu"``) from Minari-style episodes:
    dicts or objects (``minari.EpisodeData``) with ``observations`` ``(T+1,)``, ``actions`` ``(T,)`` and
    ``terminations`` ``(T,)``; T = H, or T < H for a terminated episode read through ``mapping``."""
    parsed = []
    for k, episode in enumerate(episodes):

        def field(name, episode=episode):
            return episode.get(name) if isinstance(episode, dict) else getattr(episode, name, None)

        obs, acts = field("observations"), field("actions")
        if obs is None or acts is None:
            raise TypeError(
                f"episodes[{k}]: expected observations and actions (a Minari episode), got {type(episode).__name__}"
            )
        terminations = field("terminations")
        terminations = np.zeros(len(acts), dtype=bool) if terminations is None else np.asarray(terminations, bool)
        infos = field("infos") or {}
        label_info = None
        if isinstance(infos, dict) and "label" in infos and "nu" in infos:
            label_info = (np.asarray(infos["label"]).reshape(-1)[0], np.asarray(infos["nu"]).reshape(-1)[0])
        parsed.append((obs, acts, terminations, label_info))
    return _assemble(parsed, mapping, horizon, "episodes")


def _assemble(episodes: Sequence, mapping, horizon: int | None, name: str):
    if not episodes:
        raise ValueError(f"{name}: expected at least one episode, got none")
    if mapping is not None:
        from clhf_exact.envs.toy_text import GymnasiumMDP

        if not isinstance(mapping, GymnasiumMDP):
            raise TypeError(
                f"mapping: expected a GymnasiumMDP (clhf_exact.envs.gymnasium_mdp(env)), got {type(mapping).__name__}"
            )
        horizon = mapping.mdp.horizon if horizon is None else horizon
    if horizon is not None:
        horizon = check_positive_int("horizon", horizon)
    states, actions, labels = [], [], []
    for k, (obs, acts, terminations, label_info) in enumerate(episodes):
        obs = as_index_array(f"{name}[{k}] observations", np.asarray(obs).reshape(-1))
        acts = as_index_array(f"{name}[{k}] actions", np.asarray(acts).reshape(-1))
        n_steps = len(acts)
        if len(obs) != n_steps + 1 or len(terminations) != n_steps or n_steps == 0:
            raise ValueError(
                f"{name}[{k}]: expected T + 1 observations, T >= 1 actions and T terminations, got "
                f"{len(obs)}, {n_steps} and {len(terminations)}"
            )
        if np.any(terminations[:-1]):
            raise ValueError(
                f"{name}[{k}]: terminations: expected at most the last step to terminate, got "
                f"terminated at step {int(np.flatnonzero(terminations)[0])} of {n_steps}"
            )
        target = n_steps if horizon is None else horizon
        if mapping is not None:
            flags = np.zeros(n_steps + 1, dtype=bool)
            flags[-1] = bool(terminations[-1])
            obs = mapping.index(obs, flags)
        if n_steps != target:
            if n_steps > target or not terminations[-1] or mapping is None:
                raise ValueError(
                    f"{name}[{k}]: expected {target} steps (H), got {n_steps}; only an episode that "
                    "terminated early can be padded, and only through mapping=gymnasium_mdp(env)"
                )
            obs = np.concatenate([obs, np.full(target - n_steps, obs[-1])])
            acts = np.concatenate([acts, np.zeros(target - n_steps, dtype=np.int64)])
        states.append(obs)
        actions.append(acts)
        labels.append(label_info)
    lengths = {len(a) for a in actions}
    if len(lengths) != 1:
        raise ValueError(
            f"{name}: expected episodes of one length H (or pass mapping= to pad terminated ones), got "
            f"lengths {sorted(lengths)}"
        )
    trajectories = Trajectories(np.stack(states), np.stack(actions))
    if mapping is not None and (trajectories.states.max() >= mapping.mdp.n_states):
        raise ValueError(f"{name}: observations beyond the MDP's states")
    if all(info is not None for info in labels):
        return FeedbackDataset(
            trajectories.states,
            trajectories.actions,
            np.array([int(y) for y, _ in labels]),
            np.array([float(v) for _, v in labels]),
        )
    return trajectories
