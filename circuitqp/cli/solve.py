"""``circuitqp solve PROBLEM [--engine ideal|native|ngspice] [--json]``: the circuit's answer, its certificate and
the reference. Exit 4 when the answer fails its certificate (condition and row on stderr).

``--rounds K [--rho R] [--board-seed S --tolerance PCT] [--accelerate auto|krylov|anderson|none]``: hybrid iterative refinement (:func:`circuitqp.refine.refine`,
docs/refinement.md) on one fixed circuit: round 0 as the one-shot solve, then K rounds that change only the row
sources (DAC values); a singular H is realized as H + rho I and the rounds are proximal steps. ``--json`` lists
every round (rel_error, certificate, scale, modelled DAC + settling + ADC time); the last round's certificate
decides exit 4."""
from __future__ import annotations

import json

import numpy as np

from circuitqp.cli import options as O
from circuitqp.cli._answer import certificate_json, certified_answer, enforce
from circuitqp.cli.base import Command


class Solve(Command):
    name = "solve"
    help = "solve the QP with the circuit, certify it and compare with the casadi reference"

    def add_arguments(self, p):
        p.add_argument("problem", help="QP file (.json, .mat, .qps, .mps)")
        p.add_argument("--engine", choices=["ideal", "native", "ngspice"], default="ideal",
                       help="ideal: exact piecewise-linear DC; native: the native engine's operating point; "
                            "ngspice: .op in the killable ngspice worker")
        g = p.add_argument_group("refinement (docs/refinement.md)")
        g.add_argument("--rounds", type=O.nonneg_int, default=None,
                       help="refinement rounds after the one-shot round 0 on the same circuit")
        g.add_argument("--rho", type=O.nonnegative, default=None,
                       help="proximal weight (default: 0 for positive definite H, chosen from the resistor range "
                            "for a singular H)")
        g.add_argument("--board-seed", type=O.seed, default=None, help="draw the board's part values once")
        g.add_argument("--tolerance", type=O.number(0.0, 50.0, unit="%"), default=0.0,
                       help="resistor tolerance of the drawn board (%%)")
        g.add_argument("--accelerate", choices=["auto", "krylov", "anderson", "none"], default=None,
                       help="combine the rounds of one diode state: krylov (exact digital residuals, flexible "
                            "GMRES), anderson (the board's predicted corrections), auto (default: krylov for "
                            "a positive definite H on the ideal/native engine, anderson for a singular H's "
                            "proximal rounds and for ngspice), or "
                            "take each round's correction alone (none)")
        p.add_argument("--json", action="store_true", help="print the result (with its certificate) as JSON")
        O.add_timeout(p, 60.0)
        O.add_synth_options(p)

    def check(self, args):
        from circuitqp.errors import InputError
        O.check_synth_options(args)
        refining = args.rounds is not None
        for opt, val, unset in (("--rho", args.rho, None), ("--board-seed", args.board_seed, None),
                                ("--tolerance", args.tolerance, 0.0), ("--accelerate", args.accelerate, None)):
            if val != unset and not refining:
                raise InputError(f"{opt} applies with --rounds K (hybrid refinement)")
        if refining and args.regularize:
            raise InputError("--regularize changes the problem; with --rounds use --rho (proximal rounds solve "
                             "the original QP)")
        args.one_shot = not refining
        if args.engine == "native" and not refining:
            args.rounds = 0        # the native engine's answer is the refinement driver's round 0

    def run(self, args):
        if args.rounds is not None:
            return self._refine(args)
        from circuitqp.io import load_problem
        from circuitqp.reference import solve_reference
        from circuitqp.synth import synthesize
        from circuitqp.errors import NotPositiveDefiniteError
        qp = load_problem(args.problem)
        try:
            design = synthesize(qp, **O.synth_kwargs(args))
        except NotPositiveDefiniteError as exc:
            _refuse_singular(qp, exc, args.problem)
        ref = solve_reference(design.qp)
        if args.engine == "ideal":
            from circuitqp.sim.dc import solve_dc
            volts = solve_dc(design.netlist, check=False, initial_on=design.dc_on).voltages
        else:
            from circuitqp.sim.ngspice_proc import run_op_isolated   # hard timeout: never hangs the caller
            volts = run_op_isolated(design.netlist, timeout=args.timeout)
        x, cert = certified_answer(design, volts, ref.x, engine=args.engine)
        err = float(np.max(np.abs(x - ref.x))) if x.size else 0.0
        out = {"x": x.tolist(), "objective": float(design.qp.objective(x)),
               "reference": {"x": ref.x.tolist(), "objective": float(ref.objective), "solver": ref.solver},
               "max_abs_error": err, "engine": args.engine, "hessian_error": design.hessian_error,
               "certificate": certificate_json(cert)}
        if args.json:
            print(json.dumps(out))
        else:
            print(design.summary_line())
            print(f"x = {np.array2string(x, precision=6)}  objective {out['objective']:.8g}")
            print(f"reference ({ref.solver}) objective {ref.objective:.8g}; max |x - x_ref| = {err:.3g}")
            if cert is not None:
                print(f"certificate: {'ok' if cert.ok else 'FAILED'}; primal infeasibility "
                      f"{cert.primal_infeasibility:.3g}, stationarity {cert.stationarity:.3g}, complementarity "
                      f"{cert.complementarity:.3g}")
        enforce(cert)
        return 0

    def _refine(self, args):
        from circuitqp.io import load_problem
        from circuitqp.refine import board_variations, refine
        kw = O.synth_kwargs(args)
        from circuitqp.errors import NotPositiveDefiniteError
        qp = load_problem(args.problem)
        qp.check_semidefinite()      # a nonconvex H is refused (exit 2), never "refined" into a wrong answer
        if getattr(args, "one_shot", False):
            # one-shot native answer (round 0): a singular H is refused as on the ideal engine, not proximal-solved
            try:   # --regularize: the same problem H + EPS*I as the ideal engine's one-shot answer
                qp = qp.check_convex(regularize=args.regularize)
            except NotPositiveDefiniteError as exc:
                _refuse_singular(qp, exc, args.problem)
        board = board_variations(args.tolerance) if (args.tolerance or args.board_seed is not None) else None
        res = refine(qp, engine=args.engine, rounds=args.rounds, rho=args.rho, board=board,
                     board_seed=args.board_seed, timeout=args.timeout, config=kw["config"], hessian=args.hessian,
                     accelerate=args.accelerate or "auto")
        last = res.rounds[-1]
        if args.json:
            print(json.dumps(res.as_dict()))
        else:
            print(f"refinement on {res.engine}: rho {res.rho:g} ({res.rho_rule}); modelled analog time "
                  f"{res.analog_time_s * 1e3:.3g} ms{'; stopped: ' + res.stopped if res.stopped else ''}")
            for r in res.rounds:
                print(f"  round {r.k}: rel_error {r.rel_error if r.rel_error is None else f'{r.rel_error:.3g}'}, "
                      f"KKT {r.kkt:.3g}, scale {r.scale:.3g}, {r.time.get('total', float('nan')) * 1e6:.4g} us, "
                      f"{r.mode}")
            print(f"x = {np.array2string(np.asarray(res.x), precision=8)}")
        enforce(last.certificate)
        return 0


def _refuse_singular(qp, exc, problem: str):
    """Re-raise NotPositiveDefiniteError ``exc`` of a one-shot solve: "H is not convex" for a nonconvex H, else
    with the hint that ``--rounds K`` solves a positive semidefinite H exactly."""
    from circuitqp.errors import NotPositiveDefiniteError
    qp.check_semidefinite()
    raise NotPositiveDefiniteError(f"{exc}; H is positive semidefinite, so `circuitqp solve {problem} --rounds K` "
                                   f"solves this QP exactly (proximal rounds on H + rho I)",
                                   min_eigenvalue=exc.min_eigenvalue) from None


COMMAND = Solve()
