"""Each argument's parser at its boundaries (no Dask): what is accepted, and how a refusal reads.

Written against the survivors of mutation testing (mutmut over survival_em/sweep): each case
pins a bound (>= 1, the last port, a range of one seed), a default or the exact message.
"""

from __future__ import annotations

import math
import re

import pytest

from survival_em.sweep import cli, engine
from survival_em.sweep.engine import (
    ROW_BYTES,
    TASK_BYTES,
    _check_count_arg,
    _probe,
    _scheduler_address,
    plan_sweep,
    results_memory,
)
from survival_em.sweep.tasks import (
    SweepError,
    _grid_params,
    _positive,
    claims_sweep,
    grid_sweep,
    parse_models,
    parse_param,
    parse_range,
    sarsa_sweep,
)

SMALL = ["claims", "--models", "random:0-3:3,2", "--horizon", "2", "--iterations", "2", "--no-plot"]


@pytest.mark.parametrize("text, expected", [
    ("7", range(7, 8)), ("0", range(0, 1)), ("2-2", range(2, 3)), (" 1 - 3 ", range(1, 4)),
    ("0-9", range(0, 10)), ("10-12", range(10, 13)), (5, range(5, 6)),
])
def test_parse_range_is_inclusive(text, expected):
    assert parse_range("--seeds", text) == expected


@pytest.mark.parametrize("text, message", [
    ("", r"`--seeds` is '': expected A-B or A \(integers >= 0\)$"),
    ("-1", "expected A-B or A"), ("1-", "expected A-B or A"), ("1--2", "expected A-B or A"),
    ("1.5", "expected A-B or A"), ("a-b", "expected A-B or A"), ("1-2-3", "expected A-B or A"),
    ("3-2", r"^`--seeds` is '3-2': the range ends \(2\) before it starts \(3\)$"),
])
def test_parse_range_refuses(text, message):
    with pytest.raises(SweepError, match=message):
        parse_range("--seeds", text)


@pytest.mark.parametrize("text, seeds, sizes", [
    ("random:0-3:3,2", range(0, 4), (3, 2)), ("random:5:1,1", range(5, 6), (1, 1)),
    ("random:2-4:4,3,2", range(2, 5), (4, 3, 2)),
])
def test_parse_models(text, seeds, sizes):
    assert parse_models(text) == (seeds, sizes)


@pytest.mark.parametrize("text, message", [
    ("random:0-3", r"^`--models` is 'random:0-3': expected random:A-B:S,A\[,O\]$"),
    ("random:0-3:3,2:1", "expected random:A-B:S,A"), ("grid:0-3:3,2", "expected random:A-B:S,A"),
    ("random:x:3,2", r"^`--models` is 'x': expected A-B"),
    ("random:0-3:a,2", r"^`--models` is 'random:0-3:a,2': sizes 'a,2' are not integers$"),
    ("random:0-3:3", r"^`--models` is 'random:0-3:3': sizes must be S,A or S,A,O, each >= 1$"),
    ("random:0-3:3,2,2,2", "sizes must be S,A or S,A,O"), ("random:0-3:0,2", "each >= 1"),
    ("random:0-3:3,2,0", "each >= 1"),
])
def test_parse_models_refuses(text, message):
    with pytest.raises(SweepError, match=message):
        parse_models(text)


@pytest.mark.parametrize("value", [0, -1, True, False, 1.0, None, "2"])
def test_positive_refuses_what_is_not_an_integer_at_least_1(value):
    message = rf"^`--horizon` is {re.escape(repr(value))}: expected an integer >= 1$"
    with pytest.raises(SweepError, match=message):
        _positive("--horizon", value)


def test_positive_accepts_1_and_more():
    assert _positive("--horizon", 1) == 1 and _positive("--horizon", 10**12) == 10**12


@pytest.mark.parametrize("text, expected", [
    ("poison=0.25,0.5", ("poison_factor", [0.25, 0.5])), ("drift=1", ("b_drift", [1.0])),
    ("recharge=3,5", ("recharge", [3, 5])), (" recharge = 3", ("recharge", [3])),
    ("width=4", ("width", [4])), ("scale=1e3", ("scale", [1000.0])),
])
def test_parse_param(text, expected):
    name, values = parse_param(text)
    assert (name, values) == expected
    assert [type(v) for v in values] == [type(v) for v in expected[1]]


@pytest.mark.parametrize("text, message", [
    ("recharge=3.5", r"^`--param recharge`\[0\] is '3\.5': expected an integer$"),
    ("scale=1,x", r"^`--param scale`\[1\] is 'x': expected a number$"),
    ("recharge=", r"`--param recharge`\[0\] is ''"),
    ("colour=1", r"^`--param` is 'colour=1': expected KEYWORD=V1,V2,… with KEYWORD one of width, "),
    ("recharge", "`--param` is 'recharge': expected KEYWORD"),
    ("recharge=3=4", r"^`--param recharge`\[0\] is '3=4': expected an integer$"),  # the first '=' parts
    ("colour=1", r"^`--param` is 'colour=1': expected KEYWORD=V1,V2,… with KEYWORD one of width, height, "
                 r"battery_max, battery_start, decay, recharge, battery_bins, optimum, scale, poison_factor, "
                 r"b_drift \(or poison, drift\)$"),
    ("=3", "`--param` is '=3'"),
])
def test_parse_param_refuses(text, message):
    with pytest.raises(SweepError, match=message):
        parse_param(text)


def test_grid_params_keep_the_order_given_and_refuse_repeats():
    assert list(_grid_params([("recharge", (3, 5)), ("width", [4])])) == ["recharge", "width"]
    assert _grid_params({"width": (4,), "recharge": [3]}) == {"width": [4], "recharge": [3]}
    with pytest.raises(SweepError, match=r"^`--param width` is given twice$"):
        _grid_params([("width", [4]), ("recharge", [3]), ("width", [5])])


def test_sweep_builders_check_their_numbers():
    assert claims_sweep("random:0-1:3,2", 1, 1).config == {
        "models": "random:0-1:3,2", "sizes": [3, 2], "horizon": 1, "iterations": 1, "claims": ["C9", "C11"]}
    for call, name in [(lambda: claims_sweep("random:0-1:3,2", 1, 0), "--iterations"),
                       (lambda: grid_sweep({}, 0), "--horizon"),
                       (lambda: grid_sweep({}, 2, 0), "--max-count"),
                       (lambda: sarsa_sweep("0", 10, eval_episodes=0), "--eval-episodes"),
                       (lambda: sarsa_sweep("0", 10, exact_horizon=0), "--exact-horizon"),
                       (lambda: sarsa_sweep("0", 10, eval_every=-1), "--eval-every"),
                       (lambda: sarsa_sweep("0", 10, eval_every=0), "--eval-every")]:
        with pytest.raises(SweepError, match=f"`{name}` is"):
            call()
    spec = sarsa_sweep("0-2", 25, eval_every=10)
    assert spec.rows_per_task == 25 // 10 + 2 and spec.config["eval_every"] == 10
    assert sarsa_sweep("0", 9).config["eval_every"] == 1 and sarsa_sweep("0", 30).config["eval_every"] == 3


# -- the engine's own arguments ---------------------------------------------------------------------

@pytest.mark.parametrize("value", [0, -1, True, 1.5, "2"])
def test_count_arguments_refuse_what_is_not_an_integer_at_least_1(value):
    message = rf"^`--batch` is {re.escape(repr(value))}: expected an integer >= 1$"
    with pytest.raises(SweepError, match=message):
        _check_count_arg("--batch", value)


def test_count_arguments_accept_none_and_1():
    assert _check_count_arg("--batch", None) is None and _check_count_arg("--batch", 1) is None


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:8786", "127.0.0.1:1", "tls://h:65535", "ws://h:80",
                                     "wss://h:443", "tcp://[::1]:8786", "inproc://10.0.0.1/1/2", "ucx://h:1",
                                     "tcp://X:8786", "tcp://[X]:1"])
def test_scheduler_addresses_of_each_scheme_are_accepted(address, monkeypatch):
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    assert _scheduler_address(address) == (address, "--scheduler")
    assert _scheduler_address(f" {address} ") == (address, "--scheduler")


def test_the_scheduler_comes_from_the_flag_then_the_environment(monkeypatch):
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    assert _scheduler_address(None) is None and _scheduler_address("") is None
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://h:1")
    assert _scheduler_address(None) == ("tcp://h:1", "$DASK_SCHEDULER_ADDRESS")
    assert _scheduler_address("tcp://g:2") == ("tcp://g:2", "--scheduler")
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "h")
    with pytest.raises(SweepError, match=r"^`\$DASK_SCHEDULER_ADDRESS` is 'h': expected tcp://HOST:PORT"):
        _scheduler_address(None)
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "")
    assert _scheduler_address(None) is None


@pytest.mark.parametrize("address, message", [
    ("tcp://h:0", r"^`--scheduler` is 'tcp://h:0': expected tcp://HOST:PORT \(PORT 1\.\.65535\)$"),
    ("tls://h:65536", "expected tls://HOST:PORT"), ("tcp://h:", "expected tcp://HOST:PORT"),
    ("tcp://h", "expected tcp://HOST:PORT"), ("tcp://[]:1", "expected tcp://HOST:PORT"),
    ("tcp://h:x", "expected tcp://HOST:PORT"), ("h:-1", "expected tcp://HOST:PORT"),
    ("tcp://a://b:1", r"^`--scheduler` is 'tcp://a://b:1': expected tcp://HOST:PORT"),  # the first '://'
    ("tcp://a/b:1", "expected tcp://HOST:PORT"),
    ("udp://h:1", r"^`--scheduler` is 'udp://h:1': the scheme 'udp' is not one of Dask's "
                  r"\(tcp, tls, ws, wss, inproc, ucx\)$"),
])
def test_scheduler_addresses_refused(address, message):
    with pytest.raises(SweepError, match=message):
        _scheduler_address(address)


def test_the_probe_skips_schemes_not_over_tcp_and_names_the_flag():
    assert _probe("inproc://10.0.0.1/1/2", "--scheduler") is None
    assert _probe("ucx://127.0.0.1:1", "--scheduler") is None
    with pytest.raises(SweepError, match=r"^`\$X` is '127.0.0.1:1': cannot connect \("):
        _probe("127.0.0.1:1", "$X")



class _Dialled(Exception):
    """Raised by the fake ``socket.create_connection`` after it noted what it was given."""


@pytest.mark.parametrize(("address", "host", "port"), [
    ("tcp://127.0.0.1:8786", "127.0.0.1", 8786),
    ("127.0.0.1:8786", "127.0.0.1", 8786),
    ("tls://[::1]:9001", "::1", 9001),
    ("[::1]:9001", "::1", 9001),
    ("ws://[fe80::1:2]:80", "fe80::1:2", 80),
    ("wss://sched.example:443", "sched.example", 443),
    ("tcp://Xeon-7:8786", "Xeon-7", 8786),  # only brackets are stripped
])
def test_the_probe_dials_the_host_and_port_of_the_address_with_the_timeout(address, host, port, monkeypatch):
    """The host without its scheme or IPv6 brackets, the last ':' as the port's, and
    CONNECT_TIMEOUT_S as the limit (no timeout would wait for the system's, minutes)."""
    seen = []

    def dial(where, timeout=None):
        seen.append((where, timeout))
        raise _Dialled

    monkeypatch.setattr(engine.socket, "create_connection", dial)
    with pytest.raises(_Dialled):
        _probe(address, "--scheduler")
    assert seen == [((host, port), engine.CONNECT_TIMEOUT_S)]


@pytest.mark.parametrize(("error", "cause"), [
    (ConnectionRefusedError(111, "Connection refused"), "Connection refused"),
    (TimeoutError("timed out"), "timed out"),
    (OSError(-2, "Name or service not known"), "Name or service not known"),
])
def test_the_probe_names_the_cause_by_the_systems_words(error, cause, monkeypatch):
    """The error's strerror where it has one (not its "[Errno 111] …" form), else its text."""
    def dial(where, timeout=None):
        raise error

    monkeypatch.setattr(engine.socket, "create_connection", dial)
    with pytest.raises(SweepError) as info:
        _probe("tcp://10.1.2.3:8786", "--scheduler")
    assert str(info.value) == f"`--scheduler` is 'tcp://10.1.2.3:8786': cannot connect ({cause})"


def test_the_probe_closes_the_connection_it_opened(monkeypatch):
    class Conn:
        closed = False

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            Conn.closed = True

    monkeypatch.setattr(engine.socket, "create_connection", lambda where, timeout=None: Conn())
    assert _probe("tcp://127.0.0.1:8786", "--scheduler") is None
    assert Conn.closed

def test_the_results_memory_bound_is_inclusive(tmp_path):
    spec = claims_sweep("random:0-3:3,2", 2, 2, "C9,C11")
    need = results_memory(4, 2)
    assert need == 4 * (TASK_BYTES + 2 * ROW_BYTES) and results_memory(3, 0) == 3 * (TASK_BYTES + ROW_BYTES)
    assert plan_sweep(spec, tmp_path / "o", max_memory=need).memory == need
    assert plan_sweep(spec, tmp_path / "o", max_memory=math.inf).memory == need
    with pytest.raises(SweepError, match=r"^the sweep has 4 tasks \(up to 8 rows\), whose results this "
                                         r"process holds until it ends: about 17\.0 KiB, more than the "
                                         r"17\.0 KiB allowed by `--max-memory`; split it"):
        plan_sweep(spec, tmp_path / "o", max_memory=need - 1)


def test_the_results_memory_default_is_what_the_machine_has(tmp_path, monkeypatch):
    spec = claims_sweep("random:0-3:3,2", 2, 2, "C9,C11")
    monkeypatch.setattr(engine, "available_memory", lambda: results_memory(4, 2) - 1)
    with pytest.raises(SweepError, match=r"more than the 17\.0 KiB available on this machine"):
        plan_sweep(spec, tmp_path / "o")
    monkeypatch.setattr(engine, "available_memory", lambda: None)  # cannot be told: no check
    assert plan_sweep(spec, tmp_path / "o").total == 4


def test_a_client_given_means_no_scheduler_is_read(tmp_path, monkeypatch):
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "not an address")
    spec = claims_sweep("random:0-3:3,2", 2, 2)
    assert plan_sweep(spec, tmp_path / "o", client=object()).scheduler is None
    with pytest.raises(SweepError, match="DASK_SCHEDULER_ADDRESS"):
        plan_sweep(spec, tmp_path / "o")


# -- the command line's exits ---------------------------------------------------------------------------

def test_an_interrupt_exits_130_and_a_failed_write_exits_1(tmp_path, capsys, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    out = str(tmp_path / "o")
    monkeypatch.setattr(cli, "run_sweep", interrupted)
    assert cli.main([*SMALL, "--out", out]) == 130
    assert capsys.readouterr().err == f"interrupted: what finished is in {out}; rerun with --resume\n"
    monkeypatch.setattr(cli, "run_sweep", disk_full)
    assert cli.main([*SMALL, "--out", out]) == 1
    err = capsys.readouterr().err
    assert err == "python -m survival_em.sweep claims: error: [Errno 28] No space left on device\n"


def test_the_command_line_hands_every_option_to_the_sweep(tmp_path, monkeypatch):
    seen = {}

    def record(spec, out, **kwargs):
        seen.update(spec=spec, out=out, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "run_sweep", record)
    cli.main(["grid", "--param", "recharge=3,5", "--param", "poison=0.5", "--horizon", "4",
              "--max-count", "7", "--out", "o", "--workers", "3", "--batch", "2", "--resume", "--progress",
              "--no-plot", "--max-memory", "1G"])
    assert seen["spec"] == grid_sweep([("recharge", [3, 5]), ("poison_factor", [0.5])], 4, 7)._replace(
        tasks=seen["spec"].tasks)
    assert list(seen["spec"].tasks) == list(grid_sweep({"recharge": [3, 5], "poison_factor": [0.5]}, 4).tasks)
    assert {k: seen[k] for k in ("out", "scheduler", "workers", "resume", "batch", "progress", "plot",
                                 "max_memory")} == {
        "out": "o", "scheduler": None, "workers": 3, "resume": True, "batch": 2, "progress": True,
        "plot": False, "max_memory": 2**30}
    cli.main(["sarsa", "--seeds", "1-2", "--episodes", "20", "--eval-every", "5", "--eval-episodes", "7",
              "--exact-horizon", "9", "--param", "recharge=3", "--out", "o"])
    assert seen["spec"].config == sarsa_sweep("1-2", 20, eval_every=5, eval_episodes=7, exact_horizon=9,
                                              params={"recharge": 3}).config
    assert (seen["progress"], seen["plot"], seen["resume"], seen["batch"]) == (None, True, False, None)
    cli.main(["claims", "--models", "random:0-1:3,2", "--horizon", "3", "--out", "o"])
    assert seen["spec"].config == claims_sweep("random:0-1:3,2", 3, 6, "C9,C11").config


def test_warnings_other_than_the_sweeps_keep_their_filters(tmp_path, capsys, monkeypatch):
    """A SweepWarning is shown each time, on one line; another warning as Python's filters say
    (the default: once per place)."""
    import warnings

    from survival_em.sweep.engine import SweepWarning

    def warn(*args, **kwargs):
        for _ in range(2):
            warnings.warn("an old option", DeprecationWarning, stacklevel=1)
            warnings.warn("a torn line", SweepWarning, stacklevel=1)
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "run_sweep", warn)
    with warnings.catch_warnings():
        warnings.simplefilter("default")
        assert cli.main([*SMALL, "--out", str(tmp_path / "o")]) == 130
    err = capsys.readouterr().err.splitlines()
    assert err.count("warning: a torn line") == 2
    assert err.count("warning: an old option") == 1


def test_a_finished_sweep_is_reported_and_exits_0(tmp_path, capsys, monkeypatch):
    from survival_em.sweep.engine import SweepResult

    summary = {"groups": {"C9": {"frequency": {"pass": {"k": 3, "n": 4, "p": 0.75, "ci95": [0.19, 0.99]}},
                                 "values": {"value": {"n": 0}}}}}
    result = SweepResult(tmp_path, [], 3, 1, 4, 2.0, 2, summary)
    monkeypatch.setattr(cli, "run_sweep", lambda *args, **kwargs: result)
    assert cli.main([*SMALL, "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out == (
        "3 tasks computed, 1 found done, of 4, in 2.0 s on 2 worker(s): 1.5 tasks/s\n"
        "C9: pass 3/4 = 0.75 [0.19, 0.99]\n"
        f"outputs in {tmp_path}\n")
