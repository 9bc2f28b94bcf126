"""The paper's environments and adapters for Gymnasium toy-text environments."""

from importlib.util import find_spec as _find_spec

from clhf_exact.envs.frozen_lake import FROZEN_LAKE_VARIANTS, FrozenLakeInstance, frozen_lake, frozen_lake_variant
from clhf_exact.envs.lakes import CONSTRAINT_KINDS, LakeInstance, lake
from clhf_exact.envs.toy_text import GymnasiumMDP, ToyTextTables, gymnasium_mdp, gymnasium_tables, mdp_from_gymnasium

# With gymnasium installed, importing the environments registers clhf_exact/FrozenLake-v0 and clhf_exact/Lake-v0 so
# that gymnasium.make finds them; without it the package needs no gymnasium at all.
if _find_spec("gymnasium") is not None:
    from clhf_exact.envs import gym_register as _gym_register  # noqa: F401

__all__ = [
    "CONSTRAINT_KINDS",
    "LakeInstance",
    "lake",
    "FROZEN_LAKE_VARIANTS",
    "FrozenLakeInstance",
    "GymnasiumMDP",
    "ToyTextTables",
    "frozen_lake",
    "frozen_lake_variant",
    "gymnasium_mdp",
    "gymnasium_tables",
    "mdp_from_gymnasium",
]
