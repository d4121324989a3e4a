"""The claims ledger and its oracles: ``python -m survival_em.verify``.

``claims`` (the paper's claims C1–C12), ``checks`` and ``pomdp_checks`` (the rows of the table),
``oracle`` (brute-force sums over all trajectories), ``storm`` (the Storm model checker),
``testing`` (hypothesis strategies), ``plots`` (the figures), ``cli`` (the command line),
``experiment`` (rows X1–X5: the paper's experiment scored exactly; ``python -m
survival_em.verify.experiment`` under each reading), ``independent`` (the Monte Carlo check of
C4, the identity (★) of C7, rows D1 and G1), ``rows`` (each row's kind and method),
``timing`` (``--timings``: the seconds of each stage of a run).
On top of every other layer, :mod:`survival_em.rl` included (the X rows run its Sarsa(λ),
lifetime chain and simulator); rl never imports verify.
"""
