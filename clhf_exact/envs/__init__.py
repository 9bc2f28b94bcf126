"""The paper's environments and adapters for Gymnasium toy-text environments."""

from clhf_exact.envs.frozen_lake import FrozenLakeInstance, frozen_lake
from clhf_exact.envs.toy_text import ToyTextTables, gymnasium_tables, mdp_from_gymnasium

__all__ = ["FrozenLakeInstance", "ToyTextTables", "frozen_lake", "gymnasium_tables", "mdp_from_gymnasium"]
