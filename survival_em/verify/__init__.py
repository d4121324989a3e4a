"""The claims ledger and its oracles: ``python -m survival_em.verify``.

``claims`` (the paper's claims C1–C12), ``checks`` and ``pomdp_checks`` (the rows of the table),
``oracle`` (brute-force sums over all trajectories), ``storm`` (the Storm model checker),
``testing`` (hypothesis strategies), ``plots`` (the figures), ``cli`` (the command line).
On top: may import every other layer except :mod:`survival_em.rl`.
"""
