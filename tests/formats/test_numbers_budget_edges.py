"""A signed ``nan`` is named as nan, and ``check_budget``'s default budget (the memory
available, or none when it is unknown) (survival_em.formats._numbers, _validate; issue 24, item 6)."""

import pytest

from survival_em.formats import _validate
from survival_em.formats._errors import FileTooLargeError
from survival_em.formats._numbers import NumberError, parse_real
from survival_em.formats._validate import check_budget, estimate


@pytest.mark.parametrize("token", ["nan", "-nan", "+NaN", "-NAN"])
def test_a_signed_nan_is_refused_as_nan(token):
    with pytest.raises(NumberError) as err:
        parse_real(token, infinite=True)
    assert str(err.value) == f"{token!r} is not a number (nan is refused everywhere)"


def test_the_default_budget_is_the_memory_available(monkeypatch):
    monkeypatch.setattr(_validate, "available_memory", lambda: 1000)
    check_budget("`f`", "its text", estimate(text=1000), None)
    with pytest.raises(FileTooLargeError) as err:
        check_budget("`f`", "its text", estimate(text=1001), None)
    assert str(err.value) == (
        "`f`: its text: about 1001 B needed (text 1001 B), more than the 1000 B of memory available"
    )
    with pytest.raises(FileTooLargeError, match=r"more than the 1000 B allowed by `max_bytes`$"):
        check_budget("`f`", "its text", estimate(text=1001), 1000)


def test_an_unknown_memory_or_an_infinite_budget_bounds_nothing(monkeypatch):
    monkeypatch.setattr(_validate, "available_memory", lambda: None)
    check_budget("`f`", "its text", estimate(text=2**60), None)
    check_budget("`f`", "its text", estimate(text=2**60), float("inf"))
