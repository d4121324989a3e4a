"""Long runs speak: progress lines off a terminal, a bar on one; bench sarsa's CSV as it goes."""

from __future__ import annotations

import csv
import io
import time

import pytest

from survival_em.core.progress import progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_lines_every_interval_when_not_a_terminal():
    stream = io.StringIO()
    bar = progress(100, "work", "ep", interval=0.05, stream=stream)
    bar.update(40)
    bar.set_postfix(median=7)
    time.sleep(0.3)
    bar.set_description("work: phase 2")
    time.sleep(0.2)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) >= 3
    assert lines[0].startswith("work: 40/100 ep (40 %), ") and lines[0].endswith("median=7")
    assert lines[-1].startswith("work: phase 2: 40/100 ep")
    count = len(stream.getvalue())
    time.sleep(0.15)
    assert len(stream.getvalue()) == count          # closed: no more lines


def test_silent_when_disabled_and_a_bar_on_a_terminal():
    stream = io.StringIO()
    bar = progress(10, "x", enabled=False, interval=0.01, stream=stream)
    bar.update(3)
    time.sleep(0.05)
    bar.close()
    assert stream.getvalue() == ""
    tqdm = pytest.importorskip("tqdm")
    bar = progress(10, "x", stream=_Terminal())
    assert isinstance(bar, tqdm.tqdm)
    bar.close()


def test_bench_sarsa_keeps_the_rows_of_an_interrupted_run(tmp_path, monkeypatch):
    from survival_em.rl import bench

    real = bench.run_experiment

    def interrupted(*args, on_checkpoint, **kwargs):
        def keep(checkpoint):
            on_checkpoint(checkpoint)
            if checkpoint.episodes == 100:
                raise KeyboardInterrupt

        return real(*args, on_checkpoint=keep, **kwargs)

    monkeypatch.setattr(bench, "run_experiment", interrupted)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        bench.main(["sarsa", "--episodes", "300", "--seed", "2", "--out", str(out),
                    "--eval-every", "100", "--eval-episodes", "20", "--exact-horizon", "10",
                    "--grid", "width=2,height=2,battery_max=20,battery_start=12,optimum=12,scale=60",
                    "--quiet"])
    with open(out / "sarsa.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["episodes"]) for r in rows] == [0, 100]
    assert tuple(rows[0]) == bench.CSV_COLUMNS
