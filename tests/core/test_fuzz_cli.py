"""Fuzz: command lines with at least one bad argument exit 2 before any work, every time.

Each example draws one to three malformed options (bad numbers, bad model specs, unreadable or
hostile model files, output paths that cannot be written, bad sizes, unknown flags) mixed with
valid ones, runs the command's ``main`` in-process with the work functions replaced by a trap,
and requires exit status 2 with the trap untouched: never 1, never a traceback, never work.
"""

import contextlib
import io

import numpy as np
import pytest
from _fuzz import FUZZ, memory_cap
from hypothesis import given
from hypothesis import strategies as st

from survival_em.formats.npz import save_model
from survival_em.rl import bench, groundtruth
from survival_em.verify import cli
from survival_em.worlds.random_models import random_model


class WorkStarted(AssertionError):
    pass


def _trap(*args, **kwargs):
    raise WorkStarted("work started although an argument was bad")


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    good = save_model(random_model(0, 3, 2), d / "good.npz")
    truncated = d / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:100])
    np.save(d / "array.npy", np.arange(3))
    a_file = d / "file.txt"
    a_file.write_text("x")
    (d / "folder").mkdir()
    return {"truncated": str(truncated), "npy": str(d / "array.npy"), "file": str(a_file),
            "under_file": str(a_file / "x" / "y.json"), "folder": str(d / "folder"),
            "missing": str(d / "missing.npz"), "good_out": str(d / "out.json")}


BAD_INT = st.sampled_from(["0", "-1", "1.5", "nan", "x", "", "1e3", "10**3"])
BAD_MODEL = st.sampled_from(["random:-1", "random:1:0,3", "random:x", "random:1:2", "random:1:2,3,4,5",
                             "random:1:100000,3", "random:", "paper-grid:2", "", "{missing}",
                             "{truncated}", "{npy}", "{folder}"])
BAD_SIZE = st.sampled_from(["abc", "0", "-1G", "1.5X", "", "1K"])  # 1K: every estimate exceeds it

VERIFY_BAD = {
    "--horizon": BAD_INT, "--random-models": BAD_INT, "--iterations": BAD_INT,
    "--e-step": st.sampled_from(["gradient", "", "SOFT"]),
    "--policy-class": st.sampled_from(["fsc:0", "fsc:x", "history", ""]),
    "--claims": st.sampled_from(["", "Z9", "C1,,X9"]), "--model": BAD_MODEL,
    "--json": st.sampled_from(["{folder}", "{under_file}"]),
    "--plot": st.sampled_from(["{file}", "{under_file}"]), "--max-memory": BAD_SIZE,
    "--bogus": st.just("1"),
}
VERIFY_GOOD = {"--horizon": "3", "--quiet": None, "--model": "random:1", "--json": "{good_out}",
               "--random-models": "2"}


@st.composite
def argvs(draw, bad: dict, good: dict):
    chosen = draw(st.lists(st.sampled_from(sorted(bad)), min_size=1, max_size=3, unique=True))
    options = {k: draw(bad[k]) for k in chosen}
    for k in draw(st.lists(st.sampled_from(sorted(good)), max_size=3, unique=True)):
        options.setdefault(k, good[k])
    items = list(options.items())
    items = draw(st.permutations(items))
    argv = []
    for k, v in items:
        argv += [k] if v is None else [k, v]
    return argv


def _run(main, argv, paths, traps):
    argv = [a.format(**paths) for a in argv]
    err = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stderr(err), \
            contextlib.redirect_stdout(io.StringIO()), memory_cap():
        for module, name in traps:
            mp.setattr(module, name, _trap)
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    assert code == 2, (argv, code, err.getvalue())
    assert "error" in err.getvalue()


@FUZZ
@given(argvs(VERIFY_BAD, VERIFY_GOOD))
def test_verify_bad_arguments_exit_2_before_work(paths, argv):
    if "--model" not in argv:  # the default paper grid takes seconds to build
        argv = [*argv, "--model", "random:1"]
    _run(cli.main, argv, paths, [(cli, "_run")])


GT_BAD = {"--horizon": BAD_INT, "--model": BAD_MODEL, "--discount": st.sampled_from(["1", "0", "nan", "x"]),
          "--out": st.sampled_from(["{folder}", "{under_file}"]), "--max-memory": BAD_SIZE,
          "--memoryless-policy": st.sampled_from(["{missing}", "{truncated}", "{file}"]),
          "--memoryless-maxiter": st.sampled_from(["3", "0"])}
GT_GOOD = {"--horizon": "3", "--model": "random:1", "--out": "{good_out}", "--quiet": None}


@FUZZ
@given(argvs(GT_BAD, GT_GOOD))
def test_groundtruth_bad_arguments_exit_2_before_work(paths, argv):
    if "--out" not in argv:
        argv = [*argv, "--out", "{good_out}"]
    if "--horizon" not in argv:
        argv = [*argv, "--horizon", "3"]
    if "--model" not in argv:
        argv = [*argv, "--model", "random:1"]
    _run(groundtruth.main, argv, paths, [(groundtruth, "ground_truth"),
                                          (groundtruth, "_memoryless_em")])


BENCH_BAD = {"--episodes": BAD_INT, "--seed": st.sampled_from(["-1", "x"]), "--eval-every": BAD_INT,
             "--exact-horizon": BAD_INT, "--out": st.sampled_from(["{file}", "{under_file}"]),
             "--grid": st.sampled_from(["width", "width=x", "nosuch=1", "width=1,height=1"]),
             "--max-memory": BAD_SIZE, "--trace": st.just("dutch")}
BENCH_GOOD = {"--episodes": "1", "--seed": "0", "--out": "{folder}",
              "--grid": "width=2,height=2,battery_max=4,battery_start=2,optimum=2"}


@FUZZ
@given(argvs(BENCH_BAD, BENCH_GOOD))
def test_bench_bad_arguments_exit_2_before_work(paths, argv):
    required = {"--episodes": "1", "--seed": "0", "--out": "{folder}",
                "--grid": "width=2,height=2,battery_max=4,battery_start=2,optimum=2"}
    for k, v in required.items():
        if k not in argv:
            argv = [*argv, k, v]
    _run(bench.main, ["sarsa", *argv], paths, [(bench, "run_experiment")])
