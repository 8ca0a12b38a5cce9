"""Fuzzing the SPICE reader (issue 10 "Fuzzing"): every adversarial deck gives a Netlist (that the writer writes
and the reader reads back as the same circuit) or a named InputError — never another exception, never a hang."""
import os
import sys

from hypothesis import HealthCheck, given, settings

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "io"))
from io_fuzz_strategies import classify  # noqa: E402
from spice_fuzz_strategies import VALID_DECK, read_and_use, spice_deck  # noqa: E402

QUICK = settings(max_examples=300, deadline=None, derandomize=True,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                        HealthCheck.function_scoped_fixture])


def test_the_base_deck_reads():
    from circuitqp.netlist.spice_reader import read_spice
    nl = read_spice(VALID_DECK)
    assert nl.counts()["components"] == 15 and [a.get("uic") for a in nl.analyses] == [False, True] and nl.meta["ic"] == {"out": 0.5}


@QUICK
@given(deck=spice_deck())
def test_fuzz_spice_reader(tmp_path, deck):
    outcome, detail = classify(lambda: read_and_use(deck, str(tmp_path)), time_limit=20.0)
    assert outcome in ("ok", "input_error"), f"{outcome} {detail} on deck {deck[:500]!r}"
