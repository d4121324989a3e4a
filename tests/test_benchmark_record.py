"""benchmarks/record.py writes a benchmark's output into RESULTS.md with when, where and how."""

import importlib.util
from pathlib import Path

import pytest

RECORD = Path(__file__).resolve().parents[1] / "benchmarks" / "record.py"


@pytest.fixture(scope="module")
def record():
    if not RECORD.exists():  # an installed copy without the repository's benchmarks
        pytest.skip("no benchmarks/record.py beside the tests")
    spec = importlib.util.spec_from_file_location("bench_record", RECORD)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_section_is_appended_once_and_then_replaced_alone(record):
    text = "# Benchmark results\n\n## Other\n\nkept\n"
    once = record.replace_section(text, "b.py --x", "## Recorded: b.py --x\n\nfirst\n")
    assert once.count("## Recorded: b.py --x") == 1 and "kept" in once
    twice = record.replace_section(once + "\n## Later\n\nalso kept\n", "b.py --x",
                                   "## Recorded: b.py --x\n\nsecond\n\n")
    assert "first" not in twice and "second" in twice
    assert twice.count("## Recorded: b.py --x") == 1
    assert twice.index("## Other") < twice.index("second") < twice.index("## Later")
    assert "also kept" in twice


def test_a_run_records_its_output_command_date_and_machine(record, tmp_path, capsys):
    script = tmp_path / "bench_fake.py"
    script.write_text("import sys\nprint('part  seconds')\nprint('step  ' + sys.argv[1])\n")
    results = tmp_path / "RESULTS.md"
    assert record.main(["--results", str(results), str(script), "0.25"]) == 0
    text = results.read_text()
    assert "## Recorded: bench_fake.py 0.25" in text
    assert "- command: `python benchmarks/bench_fake.py 0.25`" in text
    assert "```text\npart  seconds\nstep  0.25\n```" in text
    assert "- date: " in text and " UTC" in text and "logical cores" in text
    assert "step  0.25" in capsys.readouterr().out  # shown as it comes, too
    assert record.main(["--results", str(results), str(script), "0.5"]) == 0
    assert results.read_text().count("## Recorded:") == 2  # another command, another section
    assert record.main(["--results", str(results), str(script), "0.25"]) == 0
    assert results.read_text().count("## Recorded:") == 2  # the same command replaces its own


def test_a_failing_run_records_nothing(record, tmp_path):
    script = tmp_path / "bench_broken.py"
    script.write_text("print('half a table')\nraise SystemExit(3)\n")
    results = tmp_path / "RESULTS.md"
    results.write_text("# Benchmark results\n")
    assert record.main(["--results", str(results), str(script)]) == 3
    assert results.read_text() == "# Benchmark results\n"


def test_an_unknown_script_is_a_usage_error(record, tmp_path):
    with pytest.raises(SystemExit) as exc:
        record.main(["--results", str(tmp_path / "R.md"), "no_such_bench.py"])
    assert exc.value.code == 2
