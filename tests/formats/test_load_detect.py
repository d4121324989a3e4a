"""``detect_format`` by content (files without a known suffix): each format's first bytes, the
comments it skips, the first 4096 bytes only; and ``load``'s refusals word for word
(survival_em.formats.load; issue 24, item 6)."""

import numpy as np
import pytest

from survival_em.formats import FormatError, detect_format, load
from survival_em.formats.load import FORMATS
from survival_em.formats.npz import save_model
from survival_em.worlds.random_models import random_model

PRISM = "mdp\nmodule m\n  x : [0..1] init 0;\n  [] x=0 -> 1 : (x'=1);\nendmodule\n"


@pytest.mark.parametrize(
    ("text", "kind"),
    [
        ("discount: 0.9\nvalues: reward\n", "cassandra"),
        ("values: cost\nstates: 2\n", "cassandra"),
        ("states: 2\nactions: 1\n", "cassandra"),
        ("# a comment\n\n  states: 2\n", "cassandra"),
        ("actions: 2\nobservations: 2\nstates: 3\n", "cassandra"),  # the sizes in another order
        ("actions: 2\nobservations: 2\n", None),
        ("actions: 2\nstates: 3\n", None),
        ("actions: 2 # observations: # states: #\n", None),  # a comment is cut at its first #
        ("actions: 2 // observations: // states: //\n", None),  # ... and at its first //
        ("# states: 3\n" + PRISM, "prism"),
        (PRISM, "prism"),
        ("mdp\n", "prism"),
        ("dtmc\n", "prism"),
        ("ctmc\n", "prism"),
        ("pomdp\n", "prism"),
        ("// header\nconst int N = 2;\nmodule\ndie\nendmodule\n", "prism"),  # `module` alone on its line
        ("const int N = 2;\nmodule die\nendmodule\n", "prism"),
        ("const int N = 2;\nmodules\n", None),
        ('{\n  "jani-version": 1,\n  "name": "die"\n}\n', "jani"),
        ('  \n\t{"jani-version": 1}', "jani"),
        ('{"name": "die"}', None),
        ('// "jani-version"\n' + PRISM, "prism"),
        ("// drn\n@type: MDP\n@nr_states\n2\n", "drn"),
        ("\xff\xfe garbage", None),
    ],
)
def test_detect_by_content(tmp_path, text, kind):
    path = tmp_path / "model.txt"
    path.write_bytes(
        text.encode("utf-8", errors="surrogateescape") if "\xff" not in text else b"\xff\xfe garbage"
    )
    if kind is None:
        with pytest.raises(FormatError) as err:
            detect_format(path)
        assert str(err.value) == (
            f"`path` {str(path)!r}: unknown format (suffix '.txt'); pass `format=` "
            "one of npz, cassandra, prism, jani, drn"
        )
    else:
        assert detect_format(path) == kind


def test_bytes_that_are_not_utf8_do_not_stop_the_detection(tmp_path):
    path = tmp_path / "model"
    path.write_bytes(b"\xff\xfe\nstates: 2\nobservations: 1\n")
    assert detect_format(path) == "cassandra"


def test_only_the_first_4096_bytes_are_read(tmp_path):
    path = tmp_path / "model"
    path.write_bytes(b" " * 4091 + b"@type: MDP\n")  # the tag ends at byte 4097
    with pytest.raises(FormatError, match=r"unknown format \(suffix ''\)"):
        detect_format(path)
    path.write_bytes(b" " * 4090 + b"@type:\n")  # bytes 4091..4096: read
    assert detect_format(path) == "drn"


def test_an_npz_is_known_by_its_zip_signature(tmp_path):
    path = save_model(random_model(0, 3, 2), tmp_path / "model.bin")
    assert detect_format(path) == "npz"


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("a.NPZ", "npz"),
        ("a.POMDP", "cassandra"),
        ("a.Pomdp", "cassandra"),
        ("a.PRISM", "prism"),
        ("a.nm", "prism"),
        ("a.PM", "prism"),
        ("a.Jani", "jani"),
        ("a.DRN", "drn"),
    ],
)
def test_the_suffix_decides_in_any_case_before_the_content(tmp_path, name, kind):
    path = tmp_path / name
    path.write_text("nothing to recognise\n")
    assert detect_format(path) == kind


def test_the_format_table():
    assert FORMATS == {
        "npz": (".npz",),
        "cassandra": (".pomdp",),
        "prism": (".prism", ".nm", ".pm"),
        "jani": (".jani",),
        "drn": (".drn",),
    }


def test_an_unreadable_file_names_the_reason(tmp_path):
    folder = tmp_path / "folder"
    folder.mkdir()
    with pytest.raises(FormatError) as err:
        detect_format(folder)
    assert str(err.value) == f"`path` {str(folder)!r}: cannot be read (Is a directory)"


def test_load_refusals(tmp_path):
    missing = tmp_path / "no.npz"
    with pytest.raises(FormatError) as err:
        load(missing)
    assert str(err.value) == f"`path` {str(missing)!r}: no such file"
    path = save_model(random_model(0, 3, 2), tmp_path / "m.npz")
    with pytest.raises(FormatError) as err:
        load(path, format="xml")
    assert str(err.value) == "`format` is 'xml': expected one of npz, cassandra, prism, jani, drn"
    with pytest.raises(FormatError) as err:
        load(path, renormalize=True, death_label="x")
    assert str(err.value) == (
        f"`{path}` (npz): unexpected options ['death_label', 'renormalize']; the "
        "npz reader takes ['max_bytes']"
    )


@pytest.mark.parametrize(
    ("kind", "takes"),
    [
        ("cassandra", "['renormalize', 'rounding_atol', 'max_bytes']"),
        ("prism", "['death_label', 'survival_reward', 'constants', 'initial', 'atol', 'max_bytes']"),
        ("jani", "['death_label', 'survival_reward', 'initial', 'atol', 'max_bytes']"),
        ("drn", "['death_label', 'survival_reward', 'initial', 'drop_death', 'atol', 'max_bytes']"),
    ],
)
def test_each_reader_names_the_options_it_takes(tmp_path, kind, takes):
    path = tmp_path / "model.txt"
    path.write_text("states: 2\n")
    with pytest.raises(FormatError) as err:
        load(path, format=kind, bogus=1)
    assert (
        str(err.value) == f"`{path}` ({kind}): unexpected options ['bogus']; the {kind} reader takes {takes}"
    )


def test_load_reads_by_the_detected_or_forced_format(tmp_path):
    model = random_model(0, 3, 2)
    path = save_model(model, tmp_path / "m.bin")
    for back in (load(path), load(path, format="npz"), load(path, max_bytes=1e9)):
        assert np.array_equal(back.dense_transitions(), model.dense_transitions())


def test_a_large_file_is_not_read_whole_to_detect_it(tmp_path, monkeypatch):
    path = tmp_path / "big"
    with path.open("wb") as fh:
        fh.write(b"states: 2\nobservations: 1\n")
        fh.truncate(2**31)  # 2 GiB, sparse: only its first 4096 bytes may be read

    def whole(self):
        raise AssertionError(f"{self} read whole")

    monkeypatch.setattr(type(path), "read_bytes", whole)
    assert detect_format(path) == "cassandra"
