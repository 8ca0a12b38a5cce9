"""Shared constants and circuits for the analysis tests (imported by name; not a conftest, so that no other
test folder's conftest can shadow it)."""
import os

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MAV = os.path.join(ROOT, "netlists", "mav_clf_cbf_qp.json")

# a realistic, DC-feasible variation set: 1 % resistors, NIC set resistors trimmed to the realized stars with
# 0.1 % mismatch and a 1 % safety margin (weaker NICs; without the margin some samples have no DC operating point)
MAV_VARS = [{"name": "resistor_tol", "tol_pct": 1.0},
            {"name": "nic_mismatch", "tol_pct": 0.1, "matched": True, "margin": 0.01}]


def one_row_netlist(rs=10e3, rg=10e3, vs=0.5):
    """One equality row: star R_s from the centre c0 to z0, negative resistor -1/R_s from c0 to the input s0 (V_s),
    R_g from z0 to ground. Exact: V(z0) = V_s / (1 + e R_s / R_g) when R_s becomes R_s (1 + e)."""
    from circuitqp.netlist.ir import Component, Netlist, Readout
    nl = Netlist(title="one row")
    nl.add(Component("R", "RS0_z0", ("c0", "z0"), rs, role="star", meta={"row": 0, "node": "z0"}))
    nl.add(Component("G", "GN0", ("c0", "s0", "c0", "s0"), -1.0 / rs, role="negres", meta={"row": 0}))
    nl.add(Component("V", "VIN0", ("s0", "0"), vs, role="rowsrc", meta={"row": 0}))
    nl.add(Component("R", "RG0", ("z0", "0"), rg, role="ground", meta={"branch": 0}))
    nl.readout = Readout(["z0"], [[1.0]], [0.0])
    return nl
