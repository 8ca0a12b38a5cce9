import pytest
from hypothesis import settings

from circuitqp.data import maros_meszaros_dir

# Every hypothesis test is seeded (derandomized): the same examples on every machine and every run, so a red CI is
# reproducible; the per-test @settings only change max_examples and the like.
settings.register_profile("circuitqp", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("circuitqp")


@pytest.fixture
def mm_dir():
    d = maros_meszaros_dir()
    if not d.is_dir():
        pytest.fail(f"shared Maros–Meszaros folder missing: {d}")
    return d


@pytest.fixture(scope="session")
def acceptance_set():
    """The 200 seeded random QPs of issue 2's acceptance, each with its casadi reference and its synthesized
    design (or the RangeError that says why it cannot be realized) — built once per test session."""
    import numpy as np

    from circuitqp.errors import RangeError
    from circuitqp.reference import solve_reference
    from circuitqp.synth import synthesize
    from circuitqp.testing import random_qp
    rng = np.random.default_rng(20261213)
    out = []
    for k in range(200):
        qp = random_qp(rng, name=f"rand{k}")
        ref = solve_reference(qp)
        try:
            design = synthesize(qp)
        except RangeError as exc:
            design = exc
        out.append((qp, ref, design))
    return out
