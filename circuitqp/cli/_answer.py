"""Certified answers for the CLI: x from circuit voltages plus its KKT certificate (circuitqp.certificate)."""
from __future__ import annotations

import numpy as np


def certified_answer(design, voltages: dict, reference_x=None, engine: str = "ideal"):
    """(x (n,), Certificate) of ``design`` from node voltages {node: V}, certified against the original QP with
    the tolerances of ``engine`` ("ideal", "ngspice")."""
    ans = design.answer(voltages, reference_x=reference_x, engine=engine)
    return np.asarray(ans.x, float), ans.certificate


def certified_transient(design, result, netlist, reference_x=None):
    """(x (n,), Certificate) of the final value of a transient ``result`` of ``netlist`` (a realization of
    ``design``); the tolerance follows the realization (ideal or op-amp)."""
    from circuitqp.certificate import certify_transient
    ans = certify_transient(design, result, reference_x=reference_x, netlist=netlist)
    return np.asarray(ans.x, float), ans.certificate


def certificate_json(cert):
    """JSON-ready certificate (None when there is none)."""
    return None if cert is None else cert.as_dict()


def enforce(cert) -> None:
    """Raise CertificateError (exit 4; condition and row in the message) when ``cert`` failed."""
    if cert is not None:
        cert.raise_if_failed()


def certified_deck_answer(readout_file: str, voltages: dict, engine: str | None = None):
    """(x (n,), Certificate or None) of a simulated deck written by ``circuitqp synth``: x from the readout map in
    ``readout_file`` (OUT.readout.json) at ``voltages`` ({node: V}, e.g. a transient's final values), certified
    (multipliers from the row centre voltages, reference daqp/qpoases) against the problem the file stores under
    ``"problem"`` with the tolerance of ``engine`` (circuitqp.certificate.default_tol; default "transient-opamp"
    when the file says ``"realization": "opamp"``, else "transient"). (x, None) when the file holds no problem (a
    deck from before the problem was stored, or not written by synth)."""
    import json

    from circuitqp.certificate import certify_voltages, default_tol
    from circuitqp.io.json_io import problem_from_json
    from circuitqp.netlist.ir import Readout
    from circuitqp.reference import solve_reference
    with open(readout_file) as fh:
        d = json.load(fh)
    readout = Readout.from_json(d)
    if "problem" not in d:
        return np.asarray(readout.apply(voltages), float), None
    qp = problem_from_json(d["problem"], f"{readout_file}: problem")
    if engine is None:
        engine = "transient-opamp" if d.get("realization") == "opamp" else "transient"
    x, _, cert = certify_voltages(qp, readout, voltages, reference_x=solve_reference(qp).x,
                                  tol=default_tol(engine))
    return np.asarray(x, float), cert
