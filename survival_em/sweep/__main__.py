"""``python -m survival_em.sweep``."""

import sys

from survival_em.core.resources import huge_pages_off
from survival_em.sweep.cli import main

if __name__ == "__main__":
    huge_pages_off()  # see survival_em.core.resources.huge_pages_off
    sys.exit(main())
