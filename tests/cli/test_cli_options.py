"""Validated option types: finite, ranges, SPICE suffixes, ``--tran STEP STOP``."""
import argparse

import pytest
from hypothesis import given
from hypothesis import strategies as st

from circuitqp.cli import options as O


@pytest.mark.parametrize("text, value", [("1u", 1e-6), ("2.5meg", 2.5e6), ("10k", 1e4), ("1e-3", 1e-3),
                                         ("4.7kohm", 4.7e3), ("3", 3.0)])
def test_quantities_with_suffixes(text, value):
    assert O.positive(text) == pytest.approx(value)


@pytest.mark.parametrize("conv, text, needle", [
    (O.positive, "0", "> 0"), (O.positive, "-1", "> 0"), (O.finite, "nan", "finite"), (O.finite, "inf", "finite"),
    (O.seconds, "abc", "need a number"), (O.count, "0", ">= 1"), (O.count, "2.5", "integer"),
    (O.nonnegative, "-1e-9", ">= 0"), (O.number(0, 1, hi_open=True), "1", "< 1"),
])
def test_bad_values_raise_argparse_errors(conv, text, needle):
    with pytest.raises(argparse.ArgumentTypeError, match=needle):
        conv(text)


@given(lo=st.floats(-1e6, 1e6), width=st.floats(1e-3, 1e6), x=st.floats(allow_nan=True, allow_infinity=True))
def test_number_accepts_exactly_its_closed_range(lo, width, x):
    hi = lo + width
    conv = O.number(lo, hi)
    inside = x == x and lo <= x <= hi
    if inside:
        assert conv(repr(x)) == x
    else:
        with pytest.raises(argparse.ArgumentTypeError):
            conv(repr(x))


def _tran(argv):
    p = argparse.ArgumentParser(exit_on_error=False)
    p.add_argument("--tran", action=O.TranAction)
    return p.parse_args(argv).tran


def test_tran_action():
    assert _tran(["--tran", "1u", "1m"]) == pytest.approx((1e-6, 1e-3))
    for bad in (["-1", "1"], ["1e-3", "1e-6"], ["1", "1"], ["nan", "1"], ["1", "inf"], ["0", "1"]):
        with pytest.raises(argparse.ArgumentError, match="--tran"):
            _tran(["--tran", *bad])
