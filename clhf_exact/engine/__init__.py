"""The exact engine: every valid trajectory, the cost-augmented layered MDP and the dense cost lattice, exact
evaluation (probabilities, returns, costs, also in rational arithmetic), Theorem 2's gradients and sampling.
"""
