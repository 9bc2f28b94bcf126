"""Exact constrained optima: the Lagrangian-dual path (on the layered MDP and streamed on the lattice), the
C-CMDP and E-CMDP occupancy LPs, the best Markov policy and the C-CMDP frontier over δ.
"""
