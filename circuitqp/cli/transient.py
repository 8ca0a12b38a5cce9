"""``circuitqp transient INPUT --engine native|ngspice [--realization ideal|opamp] [--json] [--plot OUT.png]``.

INPUT is a SPICE netlist with a ``.tran`` card (a ``NAME.readout.json`` beside it gives the QP variables) or a QP
problem file (.json, .mat, .qps, .mps), which is synthesized, realized (``--realization``, op-amp ``--part``, NIC
``--nic-port``), given parasitic capacitances (``--c-variable``, ``--c-row``, ``--c-nic``, farad) and simulated
from rest with its row inputs switched on at t = 0 (a DAC update). ngspice runs in the killable worker process
(``--timeout``).

A SPICE deck's waveforms are checked against the other engine (``--check``: native <-> ngspice on the same grid,
every net within 1 mV + 0.1 % of its swing; "unchecked" with the reason when the other engine cannot run), and a
deck written by ``circuitqp synth`` (its readout map stores the problem) gets the KKT certificate of its final x.

Exit codes: 0 stable, 3 unstable (``"stable": false`` with the modes), 2 bad input (incl. floating node, source
loop, no DC path), 4 the final value failed its certificate or the waveforms disagree with the other engine, 1
internal failure. ``--json`` prints {"engine", "time", "nodes", "stable", "settling_time", "modes", "message",
"check"} (+ "x" and "certificate" for a QP or a synthesized deck); a settling time is never printed for waveforms
that did not settle.
"""
from __future__ import annotations

import json
import os

import numpy as np

from circuitqp.cli import options as O
from circuitqp.cli._answer import certificate_json, certified_transient, enforce
from circuitqp.cli.base import Command
from circuitqp.errors import InputError

QP_SUFFIXES = (".json", ".mat", ".qps", ".mps")


class Transient(Command):
    name = "transient"
    help = "transient simulation with settling time and stability verdict"
    description = __doc__

    def add_arguments(self, p):
        farad = O.number(0.0, unit="F")
        p.add_argument("input", help="SPICE netlist with a .tran card, or a QP problem file")
        p.add_argument("--engine", choices=["native", "ngspice"], default="native")
        p.add_argument("--method", choices=["auto", "exact", "bdf"], default="auto", help="native integrator")
        p.add_argument("--realization", choices=["ideal", "opamp"], default=None,
                       help="QP input: ideal or op-amp NIC circuit (default opamp); netlist input: apply to it")
        p.add_argument("--part", default="OPA2365", help="op-amp part (OPA2365, TLV9062, ADA4807)")
        p.add_argument("--nic-port", choices=["ocs", "scs"], default="ocs")
        p.add_argument("--nic-comp", type=farad, default=None, help="NIC compensation capacitor (F)")
        p.add_argument("--c-variable", type=farad, default=None, help="parasitic C on variable nets (F)")
        p.add_argument("--c-row", type=farad, default=None, help="parasitic C on row nets (F)")
        p.add_argument("--c-nic", type=farad, default=None, help="parasitic C on NIC nets (F)")
        p.add_argument("--step", type=O.seconds, default=None, help="output step (s); netlist: overrides .tran")
        p.add_argument("--stop", type=O.seconds, default=None, help="stop time (s); netlist: overrides .tran; QP input: default automatic "
                       "(10 time constants of the slowest settled mode, >= 2 ms op-amp / 10 us ideal, <= 10 s; "
                       "doubled up to twice until settled)")
        O.add_timeout(p, 120.0)
        p.add_argument("--json", action="store_true", help="print the result as JSON")
        p.add_argument("--max-points", type=O.number(2, integer=True), default=None,
                       help="decimate the JSON waveforms to this many points (>= 2)")
        p.add_argument("--plot", default=None, help="write a waveform plot (PNG file)")
        p.add_argument("--check", choices=["auto", "other", "none"], default="auto",
                       help="check the waveforms against the other engine (native <-> ngspice, every net within 1 mV "
                            "+ 0.1 %% of its swing; exit 4 when they disagree): auto = for a SPICE deck (a QP "
                            "input's answer is checked by its KKT certificate), other = always, none = never")

    def check(self, args):
        from circuitqp.devices.opamp import PARTS
        from circuitqp.fileio import check_output_file
        O.check_input_file(args.input, "INPUT")
        if args.step is not None and args.stop is not None and not args.step < args.stop:
            raise InputError(f"--step {args.step:g} must be smaller than --stop {args.stop:g} (s)")
        if args.part.upper() not in PARTS:
            raise InputError(f"--part {args.part!r}: known op-amps {', '.join(sorted(PARTS))}")
        if args.plot is not None:
            check_output_file(args.plot, "--plot")

    def run(self, args):
        from circuitqp.simulate import prepare_netlist, simulate, step_circuit
        kw = dict(part=args.part, nic_port=args.nic_port, nic_comp=args.nic_comp, c_variable=args.c_variable,
                  c_row=args.c_row, c_nic=args.c_nic, step=args.step, stop=args.stop)
        design = None
        if os.path.splitext(args.input)[1].lower() in QP_SUFFIXES:
            from circuitqp.io import load_problem
            from circuitqp.synth import synthesize
            design = synthesize(load_problem(args.input))
            nl, step, stop = step_circuit(design, realization=args.realization or "opamp", **kw)
        else:
            from circuitqp.netlist.spice_reader import expand_repeats, read_spice
            deck = read_spice(args.input)
            if args.stop is not None and any("pwl" in (c.meta or {}) for c in deck.components):
                expand_repeats(deck, args.stop)       # repeating PWL sources cover the run asked for
            nl, step, stop = prepare_netlist(deck, realization=args.realization, where=args.input, **kw)
            until = nl.meta.get("wave_until")
            if until is not None and stop > until:
                raise InputError(f"{args.input}: a repeating PWL source is defined up to {until:g} s, the run "
                                 f"asks for {stop:g} s")
        res = simulate(nl, step, stop, args.engine, args.method, args.timeout)
        x = cert = None
        if nl.readout is not None and res.stable:
            xt = res.readout(nl.readout)[:, -1]
            if np.all(np.isfinite(xt)):
                x = xt
                if design is not None:
                    from circuitqp.reference import solve_reference
                    x, cert = certified_transient(design, res, nl, solve_reference(design.qp).x)
                else:
                    from circuitqp.netlist.ir import readout_path
                    ro = readout_path(args.input)
                    if os.path.exists(ro):        # a deck written by synth: its readout map stores the problem
                        from circuitqp.cli._answer import certified_deck_answer
                        _, cert = certified_deck_answer(ro, res.final())
        check = None
        if args.check == "other" or (args.check == "auto" and design is None):
            if res.stable is not False:
                from circuitqp.simulate import cross_check
                check = cross_check(nl, res, step, float(res.time[-1]), timeout=args.timeout, method=args.method)
        if args.plot:
            from circuitqp.fileio import atomic_write_many
            from circuitqp.simulate import waveform_png
            atomic_write_many({args.plot: waveform_png(res, nl)})
        if args.json:
            out = res.to_json(args.max_points)
            if design is not None or cert is not None:
                out["x"] = None if x is None else x.tolist()
                out["certificate"] = certificate_json(cert)
            out["check"] = check
            print(json.dumps(out))
        else:
            st = "stable" if res.stable else ("UNSTABLE" if res.stable is False else "stability unknown")
            ts = f"{res.settling_time:.4g} s" if res.settling_time is not None else "not settled"
            print(f"{res.engine}: {st}, settling time {ts}; {res.message}")
            if nl.readout is not None:
                if x is not None:
                    print("final x = " + np.array2string(x, precision=6))
                else:
                    print("final x: not reached (the circuit does not settle)")
                if cert is not None:
                    print("KKT certificate: " + ("ok" if cert.ok else "FAILED"))
            if check is not None:
                print(f"checked with {check['checked_with']}: {check['reason']}")
        if res.stable is False:
            return 3
        enforce(cert)
        if check is not None and check["ok"] is False:
            from circuitqp.errors import CertificateError
            raise CertificateError(f"the {res.engine} waveforms disagree with {check['checked_with']}: "
                                   f"{check['reason']}")
        return 0


COMMAND = Transient()
