"""The per-kind table circuitqp.netlist.ir.KIND: every consumer finds its entry (writer fragment, reader syntax,
device factory, PySpice method, board part), validation follows the table, and a card written from the table reads
back as the same component."""
import subprocess
import sys

import grimp
import pytest
from hypothesis import given, settings, strategies as st

from circuitqp.board.bom import _PARTS
from circuitqp.devices import FACTORIES
from circuitqp.errors import NetlistError
from circuitqp.netlist import spice_reader
from circuitqp.netlist.ir import KIND, NODE_COUNT, Component, Netlist, kind_spec
from circuitqp.netlist.spice import CARDS, component_card, write_spice
from circuitqp.netlist.spice_reader import read_spice


def test_every_kind_has_its_writer_reader_factory_and_part():
    for k, spec in KIND.items():
        assert spec.letter == k
        assert spec.card in CARDS
        assert spec.syntax in spice_reader._ELEMENTS
        assert spec.device is None or spec.device in FACTORIES
        assert spec.part is None or spec.part in _PARTS
        assert spec.pins is None or NODE_COUNT[k] == len(spec.pins)
    assert {k for k, s in KIND.items() if s.device is None} == {"X"}     # only subcircuits have no device
    with pytest.raises(NetlistError, match="unknown component kind 'Q'"):
        kind_spec("Q")


def test_validation_follows_the_table():
    for k, spec in KIND.items():
        if spec.pins is None:
            continue
        nodes = tuple(f"n{i}" for i in range(spec.n_pins))
        with pytest.raises(NetlistError, match=f"needs {spec.n_pins} nodes"):
            Component(k, f"{k}1", nodes + ("extra",), 1.0, model="m")
        if spec.value == "positive":
            with pytest.raises(NetlistError, match="must be > 0"):
                Component(k, f"{k}1", nodes, -1.0)
        if spec.model is True:
            with pytest.raises(NetlistError, match="needs a model name"):
                Component(k, f"{k}1", nodes)


VALUED = [k for k, s in KIND.items() if s.value != "none"]


@settings(max_examples=60)
@given(kind=st.sampled_from(VALUED), value=st.floats(1e-12, 1e9), neg=st.booleans())
def test_a_card_written_from_the_table_reads_back_the_same(kind, value, neg):
    spec = KIND[kind]
    if spec.value == "coupling":            # a coupling coefficient lies in [-1, 1]
        value = value / (1.0 + value)
    if neg and spec.value != "positive":
        value = -value
    nodes = tuple(f"n{i}" for i in range(spec.n_pins - 1)) + ("0",) if spec.n_pins else ()
    nl = Netlist(title="t")
    refs = tuple(f"L{i}r" for i in range(spec.refs))      # K: the inductors it couples, in the deck too
    for r in refs:
        nl.add(Component("L", r, (r.lower(), "0"), 1e-6))
        nl.add(Component("R", f"R{r}", (r.lower(), "0"), 1e3))
    c = nl.add(Component(kind, f"{kind}x", nodes, value, meta={"refs": refs} if refs else {}))
    for n in nodes:   # give every node a DC path so the deck is a complete circuit text
        if n != "0":
            nl.add(Component("R", f"R{n}", (n, "0"), 1e3))
    back = read_spice(write_spice(nl), readout=False)[f"{kind}x"]
    assert (back.kind, back.nodes) == (c.kind, c.nodes)
    assert back.value == c.value                                   # fmt writes repr: full precision
    assert component_card(back) == component_card(c)


def test_netlist_write_needs_no_writer_import(tmp_path):
    """Netlist.write finds the SPICE writer registered by the netlist package; the IR module never imports it."""
    code = ("import sys; from circuitqp.netlist.ir import Component, Netlist; "
            "nl = Netlist(components=[Component('R', 'R1', ('a', '0'), 1e3), Component('V', 'V1', ('a', '0'), 1)]);"
            f"nl.write({str(tmp_path / 'x.cir')!r}); print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "ok"
    text = (tmp_path / "x.cir").read_text()
    assert "R1 a 0 1000.0" in text and "V1 a 0 DC 1.0" in text
    graph = grimp.build_graph("circuitqp")
    assert not graph.direct_import_exists(importer="circuitqp.netlist.ir", imported="circuitqp.netlist.spice")
    assert graph.direct_import_exists(importer="circuitqp.netlist.spice", imported="circuitqp.netlist.ir")
