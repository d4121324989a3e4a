"""``python -m survival_em.verify``: the claims ledger on a model (:mod:`survival_em.verify.cli`)."""

import sys

from survival_em.verify.cli import main

if __name__ == "__main__":  # not when a worker process re-imports this module (spawn)
    sys.exit(main())
