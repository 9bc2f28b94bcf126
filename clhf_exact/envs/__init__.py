"""The paper's environments and adapters for Gymnasium toy-text environments."""

from clhf_exact.envs.frozen_lake import FROZEN_LAKE_VARIANTS, FrozenLakeInstance, frozen_lake, frozen_lake_variant
from clhf_exact.envs.toy_text import ToyTextTables, gymnasium_tables, mdp_from_gymnasium

__all__ = [
    "FROZEN_LAKE_VARIANTS",
    "FrozenLakeInstance",
    "ToyTextTables",
    "frozen_lake",
    "frozen_lake_variant",
    "gymnasium_tables",
    "mdp_from_gymnasium",
]
