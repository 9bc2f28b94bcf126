"""Section 4 (functions over 𝒯 are statistically inefficient).

Claim: Section 4: functions over 𝒯 are likely to be statistically inefficient, as the structure of constraints is ignored.

ERM over a table of 𝒯 against ERM over S×A×S at equal K, exact F1 under the data distribution by enumeration.
The verdict is the computation's.
Usage: python paper_checks/section_4_table.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Section 4 (functions over 𝒯 are statistically inefficient)")
