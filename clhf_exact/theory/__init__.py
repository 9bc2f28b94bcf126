"""The paper's constructions: the counterexamples of Propositions 1, 3 and 4, their search, and the oracle of
Proposition 2.
"""
