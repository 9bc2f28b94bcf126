"""The paper's environments and adapters for Gymnasium toy-text environments."""

from clhf_exact.envs.frozen_lake import FROZEN_LAKE_VARIANTS, FrozenLakeInstance, frozen_lake, frozen_lake_variant
from clhf_exact.envs.lakes import CONSTRAINT_KINDS, LakeInstance, lake
from clhf_exact.envs.toy_text import GymnasiumMDP, ToyTextTables, gymnasium_mdp, gymnasium_tables, mdp_from_gymnasium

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
