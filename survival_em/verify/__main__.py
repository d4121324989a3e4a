"""``python -m survival_em.verify``: the claims ledger on a model (:mod:`survival_em.verify.cli`)."""

import sys

from survival_em.verify.cli import main

sys.exit(main())
