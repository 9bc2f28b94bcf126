"""Section 6.1: "the proposed method ... achieves a return of more than 30".

Checked as the exact best return under each named reading of the goal's reward and of the start (the chairs and
the goal are only in Figure 2(a)); inconclusive where the readings disagree. The verdict is the computation's.
Usage: python paper_checks/section_6_1_return.py
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Section 6.1 (return)")
