"""``python -m survival_em.sweep``."""

import sys

from survival_em.sweep.cli import main

if __name__ == "__main__":
    sys.exit(main())
