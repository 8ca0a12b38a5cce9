"""Strangers' decks (issue 11 items 5-6): every ordinary deck of tests/data/decks/ (textbook, vendor macro-model,
ngspice-manual and LTspice-export styles) runs natively and agrees with stock ngspice running the deck's own text
within 1 mV on the common output grid; closed forms where they exist; every deck of tests/data/decks/refused/ is
refused with a NetlistError naming its file and line.

ngspice gets the deck as written, with three harness changes only: the ``.control`` block is left out (it would
``wrdata`` files and ``plot``), ``.include``/``.lib`` paths are made absolute (ngspice resolves them against its
working folder; PSpice's ``.lib FILE`` without a section, which ngspice rejects, becomes ``.include FILE``), and one
``.tran`` with TMAX = step/10 plus tight ``.options`` is appended, so the reference is accurate to well below the
1 mV compared."""
import glob
import math
import os
import re

import numpy as np
import pytest

from circuitqp.errors import InputError, NetlistError
from circuitqp.netlist.spice import write_spice
from circuitqp.netlist.spice_reader import read_spice
from circuitqp.sim.ngspice_proc import run_transient_isolated
from circuitqp.sim.transient import transient

DECKS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "decks")
TOL = 1e-3          # V, native vs ngspice on the common grid
TIGHT = "reltol=1e-6 abstol=1e-13 vntol=1e-9"

# per-deck harness settings that differ from the default (each one says why)
SPECIAL = {
    # ngspice itself stops with "timestep too small" at the tight options; its own reltol 1e-4 runs
    "bridge_rectifier.cir": {"ng_options": "reltol=1e-4"},
    # ngspice sets no breakpoints at the corners of a repeated PWL period: a finer TMAX keeps its interpolation
    # error at a corner (slope x TMAX / 4) at 0.1 mV
    "pwl_repeat_mid.cir": {"tmax_div": 100},
    "pwl_repeat_td.cir": {"tmax_div": 50},
    # the clamp knees: at TMAX = step/10 ngspice itself is 3.4 mV from its converged run, at step/100 4e-5 V
    "opamp_vendor_fh.cir": {"tmax_div": 100},
    "opamp_vendor_fh_1g.cir": {"tmax_div": 100},
    # the diode's turn-off: at TMAX = step/10 ngspice is 1.2 mV from the converged waveform, at step/100 0.38 mV
    "pspice_style.cir": {"tmax_div": 100},
}

# decks on which the native engine is known to miss the 1 mV (strict xfail: a tracked bug, reported)
KNOWN_MISS = {
    "opamp_vendor_fh.cir": "native BDF at the 5 us output step is 4.2 mV off ngspice (TMAX 0.05 us) at the output "
                           "clamps' knees; at a 0.05 us step 4.3e-5 V: the integrator's error control, not the deck",
    "opamp_vendor_fh_1g.cir": "native BDF at the 5 us output step is 13.6 mV off ngspice (TMAX 0.05 us) at the "
                              "output clamps' knees; at a 0.05 us step 1.0e-4 V",
    "pspice_style.cir": "native BDF at the 10 ns output step is 3.7 mV off ngspice (TMAX 0.1 ns) at the diode's "
                        "turn-off (TT = 20 ns) and 4.0 mV off its own 0.1 ns run, which is 0.38 mV from ngspice",
}

# uic decks with a node no IC fixes, whose t = 0 value is the consistent algebraic one (ngspice; natively
# circuitqp.sim.transient.consistent_uic_start; was 0 V)
UIC_T0 = {"rlc_series_ic.cir": "b"}


def ordinary_decks():
    return sorted(os.path.basename(p) for p in glob.glob(os.path.join(DECKS, "*.cir")))


def refused_decks():
    return sorted(os.path.basename(p) for p in glob.glob(os.path.join(DECKS, "refused", "*.cir")))


def ngspice_text(path: str, tran: dict, options: str = TIGHT, tmax_div: float = 10.0) -> str:
    """The deck's own text for ngspice (see the module docstring for the three harness changes)."""
    base = os.path.dirname(path)
    out, control = [], False
    with open(path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    for ln in lines:
        low = ln.strip().lower()
        if low.startswith(".control"):
            control = True
            continue
        if low.startswith(".endc"):
            control = False
            continue
        if control or low.startswith(".tran") or low == ".end" or low.startswith(".backanno"):
            continue
        m = re.match(r"(?i)^(\.include|\.inc|\.lib)\s+['\"]?([^'\"\s]+)['\"]?(.*)$", ln.strip())
        if m and (m.group(1).lower() != ".lib" or m.group(3).strip()):
            ln = f"{m.group(1)} {os.path.join(base, m.group(2))}{m.group(3)}"
        elif m and os.path.isfile(os.path.join(base, m.group(2))):      # PSpice's .lib FILE: ngspice's .include
            ln = f".include {os.path.join(base, m.group(2))}"
        out.append(ln)
    uic = " uic" if tran.get("uic") else ""
    out += [f".options {options}" if options else "",
            f".tran {tran['step']!r} {tran['stop']!r} {tran['start']!r} {tran['step'] / tmax_div!r}{uic}", ".end"]
    return "\n".join(out) + "\n"


def _tran(nl):
    return [a for a in nl.analyses if a["type"] == "tran"][-1]


def _errors(nl, nat, ref, first: int = 0) -> dict:
    """max |native - ngspice| (V) per top-level net ngspice also reports (ngspice spells nets as the deck does)."""
    orig = {k: v.lower() for k, v in nl.meta.get("net_names", {}).items()}
    out = {}
    for k, v in nat.nodes.items():
        name = orig.get(k, k)
        if name in ref.nodes:
            out[k] = float(np.abs(v[first:] - ref.nodes[name][first:]).max())
    return out


_CACHE = {}


def reference(name):
    """(netlist, ngspice result on the deck's own text) of deck ``name``, computed once per test session."""
    if ("ng", name) not in _CACHE:
        path = os.path.join(DECKS, name)
        nl = read_spice(path)
        tr = _tran(nl)
        spec = SPECIAL.get(name, {})
        text = ngspice_text(path, tr, spec.get("ng_options", TIGHT), spec.get("tmax_div", 10.0))
        _CACHE["ng", name] = (nl, run_transient_isolated(text, tr["step"], tr["stop"], tr["start"], timeout=120))
    return _CACHE["ng", name]


def run_pair(name):
    """(netlist, native result, ngspice result) of deck ``name``, computed once per test session."""
    nl, ref = reference(name)
    if ("native", name) not in _CACHE:
        _CACHE["native", name] = transient(nl)
    return nl, _CACHE["native", name], ref


def test_the_corpus_is_large_enough():
    assert len(ordinary_decks()) >= 30 and len(refused_decks()) >= 15


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_MISS[n]))
                                  if n in KNOWN_MISS else n for n in ordinary_decks()])
def test_native_matches_ngspice_on_the_deck_as_written(name):
    nl, nat, ref = run_pair(name)
    assert nat.completed, nat.message
    errs = _errors(nl, nat, ref, 0)      # t = 0 included: under uic the consistent start (consistent_uic_start)
    assert errs
    worst = max(errs, key=errs.get)
    assert errs[worst] < TOL, f"{name}: node {worst} {errs[worst]:.3g} V"
    assert max(float(np.abs(v).max()) for v in nat.nodes.values()) > 0.05      # the deck does something


@pytest.mark.parametrize("name", sorted(UIC_T0))
def test_uic_first_sample_is_the_consistent_value(name):
    nl, nat, ref = run_pair(name)
    node = UIC_T0[name]
    assert abs(nat.node(node)[0] - ref.nodes[node][0]) < TOL


@pytest.mark.parametrize("name", ordinary_decks())
def test_the_written_deck_runs_the_same_in_ngspice(name):
    """What ``circuitqp transient --engine ngspice`` runs: the reader's netlist written back (F/H cards, expanded
    PWL repeats, flattened subcircuits) agrees with ngspice on the original text."""
    nl, ref = reference(name)
    tr = _tran(nl)
    spec = SPECIAL.get(name, {})
    nl2 = nl.copy()
    nl2.options = {**nl2.options, **dict((kv.split("=")[0], float(kv.split("=")[1]))
                                         for kv in spec.get("ng_options", TIGHT).split())}
    back = run_transient_isolated(nl2, tr["step"], tr["stop"], tr["start"], tmax=tr["step"] / spec.get("tmax_div", 10),
                                  uic=tr["uic"], timeout=120)
    first = 1 if name in UIC_T0 else 0
    common = [k for k in nl.nodes() if k in back.nodes]
    orig = {k: v.lower() for k, v in nl.meta.get("net_names", {}).items()}
    errs = {k: float(np.abs(back.nodes[k][first:] - ref.nodes[orig.get(k, k)][first:]).max())
            for k in common if orig.get(k, k) in ref.nodes}
    assert errs and max(errs.values()) < TOL, errs


# ------------------------------------------------------------------------------------------ closed forms
def _rc(t):
    return 1.0 - np.exp(-t / 1e-3)


def _rl(t):
    return np.where(t > 0, 2.0 * np.exp(-t * 100.0 / 10e-3), 0.0)     # the source is 0 V at t = 0 (1 ns edge)


def _rlc(t):
    R, L, C = 5.001, 1e-3, 1e-6            # series loop L1, R1, C1 and the 1 mOhm R2 in series, v_C(0) = 1 V, i(0) = 0
    a, w0 = R / (2 * L), 1 / math.sqrt(L * C)
    wd = math.sqrt(w0 ** 2 - a ** 2)
    return np.exp(-a * t) * (np.cos(wd * t) + a / wd * np.sin(wd * t))


def _dot_ic(t):
    return 0.5 + 0.4 * np.exp(-t / 0.5e-3)  # .ic 0.9 V released to 0.5 V through 1k || 1k on 1 uF


def _ccvs(t):
    return 2e3 * 1e-3 * np.sin(2 * np.pi * 1e4 * t) * 1e3 / 1010.0    # H = 2k x I(Vm), I(Vm) = I1 Ra/(Ra+Rb)


def _param_rc(t):
    # R1 = 2k, C = 0.5 uF, R2 = half(2k) * 3 = 3k; step of 3.3 V at td = tau/10 = 0.1 ms (1 ns edge)
    tau = (2e3 * 3e3 / 5e3) * 0.5e-6
    s = np.clip(t - 1e-4, 0.0, None)
    return np.where(t > 1e-4, 3.3 * 3e3 / 5e3 * (1 - np.exp(-s / tau)), 0.0)


# node, closed form, native method, its tolerance (V): the source edges' 1 ns ramps are the only model difference.
# The H deck has a capacitor across the H output (a C-source loop, index 2): the exact engine refuses it
# (HigherIndexError) and auto integrates it with BDF2
ANALYTIC = {"rc_lowpass_textbook.cir": ("out", _rc, "exact", 1e-5), "rl_step_gnd.cir": ("out", _rl, "exact", 1e-4),
            "rlc_series_ic.cir": ("c", _rlc, "exact", 1e-9), "dot_ic_no_uic.cir": ("a", _dot_ic, "exact", 1e-9),
            "ccvs_transresistance.cir": ("out", _ccvs, "auto", 1e-7),
            "param_func_expr.cir": ("out", _param_rc, "exact", 1e-4)}


@pytest.mark.parametrize("name", sorted(ANALYTIC))
def test_closed_form_solutions(name):
    """The exact engine meets the closed form; the default (``auto``) run and ngspice within the suite's 1 mV
    (auto takes the BDF2 integrator under uic: 6.8e-4 V of phase error on the RLC ringdown, reported)."""
    nl, nat, ref = run_pair(name)
    node, f, method, tol = ANALYTIC[name]
    own = transient(nl, method=method)
    assert own.engine == ("native-exact" if method == "exact" else "native-bdf")
    assert np.abs(own.node(node) - f(own.time)).max() < tol
    ana = f(nat.time)
    assert np.abs(nat.node(node) - ana).max() < TOL
    assert np.abs(ref.nodes[node] - ana).max() < TOL


# ------------------------------------------------------------------------------------------ refusals
@pytest.mark.parametrize("name", refused_decks())
def test_refused_decks_name_the_file_and_line(name):
    path = os.path.join(DECKS, "refused", name)
    with open(path, encoding="utf-8") as fh:
        pattern = re.search(r"^\* refuse: (.*)$", fh.read(), re.M).group(1)
    with pytest.raises(InputError) as err:
        transient(read_spice(path))
    assert isinstance(err.value, NetlistError)
    assert re.search(pattern, str(err.value)), str(err.value)


def test_cli_refuses_with_exit_2_and_the_line_and_writes_nothing(tmp_path, capsys):
    from circuitqp.cli import main
    plot = tmp_path / "w.png"
    code = main(["transient", os.path.join(DECKS, "refused", "cccs_bad_controller.cir"), "--plot", str(plot)])
    err = capsys.readouterr().err
    assert code == 2 and "cccs_bad_controller.cir:5" in err and "Traceback" not in err
    assert not plot.exists()


def test_cli_runs_a_vendor_style_deck_with_f_and_h_on_both_engines(capsys):
    import json
    from circuitqp.cli import main
    finals = []
    for engine in ("native", "ngspice"):
        code = main(["transient", os.path.join(DECKS, "ccvs_transresistance.cir"), "--engine", engine, "--json"])
        out = json.loads(capsys.readouterr().out)
        assert code == 0 and out["stable"] is True
        finals.append(np.asarray(out["nodes"]["out"]))
    assert np.abs(finals[0] - finals[1]).max() < TOL


def test_cli_stop_beyond_the_deck_extends_a_repeating_pwl(capsys):
    import json
    from circuitqp.cli import main
    code = main(["transient", os.path.join(DECKS, "pwl_repeat_td.cir"), "--stop", "400u", "--json"])
    out = json.loads(capsys.readouterr().out)
    t, v = np.asarray(out["time"]), np.asarray(out["nodes"]["in"])
    # period 40 us, delay 5 us: at 340 us the source is 15 us into its ninth period, on its 1 V plateau
    # (10-20 us), and at 360 us 35 us into it, on the 0 V tail (30-40 us)
    assert code == 0 and t[-1] == pytest.approx(400e-6)
    assert v[np.argmin(np.abs(t - 340e-6))] == pytest.approx(1.0, abs=1e-9)
    assert v[np.argmin(np.abs(t - 360e-6))] == pytest.approx(0.0, abs=1e-9)
