"""``python -m survival_em.cli``: the ``survival-em`` command (:func:`survival_em.cli.main.main`)."""

import sys

from survival_em.cli.main import main

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
