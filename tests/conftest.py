"""Shared test configuration: hypothesis settings profiles, and no transparent huge pages.

``ci`` (the default) is derandomised, so every run draws the same examples;
``dev`` explores more.  Choose with ``HYPOTHESIS_PROFILE=dev pytest``.

The test run turns transparent huge pages off for itself and its xdist workers (they inherit
the flag), as the command-line tools do (:func:`survival_em.core.resources.huge_pages_off`):
on the 2-core machines CI runs on, the fast subset took 95 s with them (17 s of it in the
kernel, touching fresh huge pages) and 65 s without. ``SURVIVAL_EM_HUGE_PAGES=1`` keeps them.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

from survival_em.core.resources import huge_pages_off

huge_pages_off()

settings.register_profile(
    "ci",
    deadline=None,
    max_examples=30,
    derandomize=True,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "dev",
    deadline=None,
    max_examples=300,
    print_blob=True,
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


# -- the kernel backends ------------------------------------------------------------------------

import pytest  # noqa: E402

from survival_em.core import kernels as _kernels  # noqa: E402

#: Every backend this install can run; a kernel test takes the ``kernel_backend`` fixture
#: to run once on each (numba is optional).
KERNEL_BACKENDS = ("numpy", "numba") if _kernels.HAVE_NUMBA else ("numpy",)


@pytest.fixture(params=KERNEL_BACKENDS)
def kernel_backend(request):
    """Run the test with the selector forced to each available backend in turn."""
    with _kernels.use_backend(request.param):
        yield request.param
