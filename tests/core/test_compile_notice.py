"""The progress displays say so while numba compiles (issue 21: no silent wait at "0/20 it")."""

import io
import os
import re
import subprocess
import sys

import pytest

from survival_em.core import kernels as _kernels
from survival_em.core import progress as _progress


def test_notice_shows_beside_an_open_display_and_goes_away():
    stream = io.StringIO()
    bar = _progress.progress(total=20, desc="EM", unit="it", enabled=True, interval=3600,
                             stream=stream)
    try:
        _progress.notice(_kernels.COMPILING)
        _progress.notice(None)
        _progress.notice(_kernels.COMPILING)  # the same note again: no second line
        assert stream.getvalue() == f"EM: 0/20 it (0 %), 0 s ({_kernels.COMPILING})\n"
        _progress.notice(None)
        assert _kernels.COMPILING not in bar._line()
    finally:
        bar.close()
        _progress.notice(None)


def test_a_display_opened_during_a_notice_shows_it():
    stream = io.StringIO()
    _progress.notice("compiling")
    try:
        bar = _progress.progress(total=None, desc="stage", enabled=True, interval=3600,
                                 stream=stream)
        assert bar._line() == "stage (0 s) (compiling)"
        bar.close()
    finally:
        _progress.notice(None)


def test_notice_rewrites_a_tqdm_bar_and_restores_it():
    tqdm = pytest.importorskip("tqdm").tqdm
    bar = _progress._opened(tqdm(total=3, desc="EM", file=io.StringIO()))
    try:
        _progress.notice("compiling")
        assert bar.desc == "EM (compiling)"
        _progress.notice(None)
        assert bar.desc == "EM"
    finally:
        bar.close()


@pytest.mark.slow  # a cold compile of EM's kernels: tens of seconds
@pytest.mark.skipif(not _kernels.HAVE_NUMBA, reason="numba is not installed")
def test_em_says_it_is_compiling_on_a_cold_cache(tmp_path):
    # a fresh interpreter, an empty numba cache, a model above auto's size: EM's progress
    # line names the compile (the kernels' compile listener) before its first iteration
    code = ("from survival_em.core import kernels as _kernels\n"
            "from survival_em.worlds.random_models import random_model\n"
            "from survival_em import run_em\n"
            "m = random_model(1, 60, 3, sparse=True)\n"
            "assert _kernels.backend(m) == 'numba', m.transition_matrix.nnz\n"
            "run_em(m, 3, 1, progress=True)\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path), "SURVIVAL_EM_KERNELS": "auto"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert re.search(rf"EM: 0/1 it \(0 %\), \d+ s \({_kernels.COMPILING}\)", out.stderr)
