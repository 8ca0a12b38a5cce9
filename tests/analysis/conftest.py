"""Fixtures for the Monte Carlo / error-model tests."""
import pytest

from analysis_common import MAV, MAV_VARS, ROOT, one_row_netlist  # noqa: F401 - re-exported for old imports


@pytest.fixture(scope="session")
def mav_qp():
    from circuitqp.io import load_problem
    return load_problem(MAV)


@pytest.fixture(scope="session")
def mav_problem(mav_qp):
    from circuitqp.analysis.montecarlo import prepare
    return prepare(mav_qp)
