"""Learning from feedback: feedback models and datasets (Assumption 1), decision functions, losses (Assumption 2),
metrics, Theorem 1's bounds, CCPG (Algorithm 1), ICRL and PPO.
"""
