"""The stability verdict linearizes a junction diode's charge too: at a reverse bias V_R the only mode of
R || C_j is s = -1 / (R C_j(V_R)), C_j = CJO / (1 + V_R / VJ)^M (SPICE's depletion capacitance)."""
import numpy as np
import pytest

from circuitqp.netlist.spice_reader import read_spice
from circuitqp.sim.mna import Circuit
from circuitqp.sim.op import operating_point
from circuitqp.sim.stability import analyze


@pytest.mark.parametrize("vr", [0.0, 2.0, 5.0])
def test_verdict_mode_is_the_depletion_rc_pole(vr):
    R, CJO, VJ, M = 10e3, 10e-12, 0.7, 0.5
    deck = f"""varactor at a reverse bias
V1 in 0 DC {-vr}
R1 in a {R}
D1 a 0 dvar
.model dvar D(IS=1e-16 CJO={CJO} VJ={VJ} M={M})
.end
"""
    ckt = Circuit(read_spice(deck))
    x = operating_point(ckt)
    v = analyze(ckt, x_op=x)
    va = x[ckt.index["a"]]
    cj = CJO / (1 - va / VJ) ** M                # va = -V_R (to the gmin / saturation-current offset)
    lam = np.asarray(v.eigenvalues)
    assert v.stable
    assert lam.size == 1
    np.testing.assert_allclose(lam[0].real, -1.0 / (R * cj), rtol=1e-6)


def test_an_engine_without_junction_charge_refuses_the_circuit():
    from circuitqp.errors import InputError
    from circuitqp.sim.transient import transient
    deck = """tt diode
V1 in 0 PULSE(1 -1 30n 1n 1n 1u 3u)
R1 in a 100
D1 a 0 dtt
.model dtt D(IS=1e-14 N=1 TT=100n)
.end
"""
    with pytest.raises(InputError, match="junction charge.*D1"):
        transient(read_spice(deck), 1e-9, 60e-9, method="bdf-legacy")
    assert transient(read_spice(deck), 1e-9, 60e-9, method="bdf").engine == "native-bdf"
