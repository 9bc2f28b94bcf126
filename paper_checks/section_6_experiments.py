"""Section 6's experiment rows (Figures 3–6), read from the experiments' saved results in the working directory.

Rows: "Section 6.1 (Figures 3–4)" (`clhf-exact frozenlake`), "Section 6.2 (Figure 5)" (`clhf-exact safety-gym ccpg`),
"Section 6.3 (Figure 6)" (`clhf-exact safety-gym run`); each is not-checked, naming the command, without saved results.
Usage: python paper_checks/section_6_experiments.py "Section 6.3 (Figure 6)"
"""

import sys

from clhf_exact.claims.script import main

if __name__ == "__main__":
    claim = sys.argv.pop(1) if len(sys.argv) > 1 and not sys.argv[1].startswith("-") else "Section 6.1 (Figures 3–4)"
    main(claim)
