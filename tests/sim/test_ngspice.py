"""The exported netlists, solved by stock ngspice through PySpice's shared library."""
import numpy as np
import pytest

from circuitqp.control.qp_builder import mav_qp_example, saturation_qp_example
from circuitqp.errors import NgspiceError
from circuitqp.reference import solve_reference
from circuitqp.sim import ngspice
from circuitqp.sim.dc import solve_dc
from circuitqp.synth import synthesize


def rel_err(x, ref):
    return float(np.max(np.abs(x - ref)) / max(1.0, np.max(np.abs(ref))))


@pytest.mark.parametrize("make", [mav_qp_example, saturation_qp_example])
@pytest.mark.parametrize("hessian", ["exact", "paper"])
def test_mav_netlists_through_ngspice_op(make, hessian):
    qp = make()
    design = synthesize(qp, hessian=hessian)
    v = ngspice.run_op(design.netlist, timeout=30)
    x = design.netlist.readout.apply(v)
    ref = solve_reference(qp)
    ideal = design.solve_ideal()
    # ngspice agrees with the exact piecewise-linear solve (the diode drop is trimmed out of the row sources)
    assert rel_err(x, ideal) < 1e-6
    if hessian == "exact":
        assert rel_err(x, ref.x) < 1e-6


def test_ngspice_reads_back_the_ir_counts():
    design = synthesize(mav_qp_example())
    res = ngspice.run_deck(ngspice._deck(design.netlist), timeout=30)
    vec = res["vectors"]
    nodes = [k for k in vec if "#" not in k and not k.startswith("@")]
    branches = [k for k in vec if k.endswith("#branch")]
    counts = design.netlist.counts()
    assert len(nodes) == counts["nodes"]
    assert len(branches) == counts.get("V", 0)
    # every IR node is an ngspice node and vice versa
    assert set(nodes) == set(design.netlist.nodes())


def test_ngspice_matches_ideal_solver_on_a_linear_circuit():
    # no diodes: both solvers solve the same linear equations, so they agree to ngspice's tolerances
    from circuitqp.netlist.ir import Component, Netlist
    nl = Netlist(components=[Component("V", "V1", ("a", "0"), 1.5), Component("R", "R1", ("a", "b"), 1e3),
                             Component("G", "GN1", ("b", "c", "b", "c"), -2e-4), Component("R", "R2", ("c", "0"), 2e3),
                             Component("R", "R3", ("b", "0"), 4.7e3)])
    v = ngspice.run_op(nl)
    ideal = solve_dc(nl).voltages
    for k in ("a", "b", "c"):
        assert abs(v[k] - ideal[k]) < 1e-9


def test_ngspice_rejected_deck_and_failed_run_are_named_errors():
    from circuitqp.errors import NetlistError
    with pytest.raises(NetlistError, match="unknown subckt"):
        ngspice.run_deck("* bad\nX1 a 0 nosub\nR1 a 0 1k\n.op\n.end\n", timeout=5)
    with pytest.raises(NgspiceError, match="singular matrix"):
        ngspice.run_deck("* loop\nV1 a 0 DC 1\nV2 a 0 DC 2\n.op\n.end\n", timeout=5)


def test_ngspice_timeout_halts_the_run():
    # a long transient with a tiny step cannot finish in 0.2 s: halted, named error, no hang
    deck = "* slow\nV1 a 0 SIN(0 1 1e6)\nR1 a b 1k\nC1 b 0 1n\n.tran 1e-12 1e-3\n.end\n"
    with pytest.raises(NgspiceError, match="did not finish"):
        ngspice.run_deck(deck, timeout=0.2)
    # the instance is still usable afterwards
    assert ngspice.run_op(ngspice_linear := "* ok\nV1 a 0 DC 1\nR1 a 0 1k\n.op\n.end\n")["a"] == 1.0


def test_ngspice_repeated_runs_release_circuits():
    design = synthesize(saturation_qp_example())
    ng = ngspice.shared()
    before = list(ng.plot_names)
    for _ in range(20):
        ngspice.run_op(design.netlist)
    assert list(ng.plot_names) == before


def test_200_random_qps_through_stock_ngspice_within_1e5(acceptance_set):
    """Acceptance of issues 2 and 10: the 200 seeded QPs, each deck as written, run by stock ``ngspice -b``
    (binary rawfile, full precision): every realizable one solved and within 1e-5 of casadi; the in-process
    library gives the same voltages on the same decks."""
    import importlib.util
    import os
    import shutil
    from circuitqp.errors import CircuitQPError
    from circuitqp.netlist.spice import write_spice
    if shutil.which("ngspice") is None:
        pytest.skip("the ngspice program is not installed")
    spec = importlib.util.spec_from_file_location(
        "ngspice_accuracy", os.path.join(os.path.dirname(__file__), "..", "..", "tools", "ngspice_accuracy.py"))
    acc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(acc)
    errs, failed, agree = [], [], []
    designs = [(qp, ref, d) for qp, ref, d in acceptance_set if not isinstance(d, Exception)]
    for k, (qp, ref, design) in enumerate(designs):
        try:
            volts, _ = acc.stock_op(write_spice(design.netlist), timeout=20)
        except CircuitQPError as exc:
            failed.append(f"{qp.name}: {exc}")
            continue
        errs.append(rel_err(design.netlist.readout.apply(volts), ref.x))
        if k % 10 == 0:
            lib = ngspice.run_op(design.netlist, timeout=20)
            agree.append(max(abs(lib[n] - volts[n]) for n in volts))
    errs = np.array(errs)
    print(f"stock ngspice -b: {errs.size} solved, {len(failed)} failed, median {np.median(errs):.3g}, "
          f"p90 {np.quantile(errs, 0.9):.3g}, max {errs.max():.3g}, within 1e-6: {int((errs <= 1e-6).sum())}")
    assert len(designs) >= 180 and not failed, failed[:3]
    assert errs.max() <= 1e-5, (errs.max(), int(np.argmax(errs)))
    assert max(agree) <= 1e-9


def test_pyspice_circuit_has_the_ir_elements_and_solves_the_same():
    from circuitqp.netlist.pyspice_writer import to_pyspice
    design = synthesize(saturation_qp_example())
    circuit = to_pyspice(design.netlist)
    names = {e.name.upper() for e in circuit.elements}
    assert names == {c.name.upper() for c in design.netlist.components}
    deck = str(circuit) + ".options " + " ".join(f"{k}={v}" for k, v in design.netlist.options.items()) \
        + "\n.op\n.end\n"
    v = ngspice.run_op(deck)
    x = design.netlist.readout.apply(v)
    assert rel_err(x, design.solve_ideal()) < 1e-3
