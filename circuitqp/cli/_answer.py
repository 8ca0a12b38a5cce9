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
