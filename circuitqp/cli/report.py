"""``circuitqp report PROBLEM [--samples N] [--design FILE] --out DIR``: accuracy, settling and stability report
(see :mod:`circuitqp.analysis.report` for what it computes and writes)."""
from __future__ import annotations

import json

from circuitqp.cli import options as O
from circuitqp.cli.base import Command


class Report(Command):
    name = "report"
    help = "Monte Carlo accuracy, settling and stability report; error model; design answers"

    @property
    def description(self):
        from circuitqp.analysis import report
        return report.__doc__

    def add_arguments(self, p):
        from circuitqp.analysis.report import COUPLING_PF, DIGIPOT_BITS, NIC_DESIGNS, PART_ORDER, TOLERANCES
        pct = O.number(0.0, unit="%")
        p.add_argument("problem", help="QP file (.json .mat .qps .mps)")
        p.add_argument("--samples", type=O.number(4, integer=True), default=1000,
                       help="main-sweep samples (>= 4, default 1000)")
        p.add_argument("--design", default=None, help="SPICE deck from `circuitqp synth` (default: synthesize)")
        p.add_argument("--out", required=True, help="output folder")
        p.add_argument("--scheduler", default=None, help="dask scheduler address (default: local cluster; 'inline')")
        p.add_argument("--workers", type=O.count, default=None, help="local workers (>= 1; default: one per core)")
        p.add_argument("--seed", type=O.seed, default=0)
        p.add_argument("--tolerance", type=pct, default=1.0, help="resistor tolerance of the main sweep (%%)")
        p.add_argument("--nic-design", choices=sorted(NIC_DESIGNS), default="reference",
                       help="board NIC design: 'reference' (default; circuitqp.realize.REFERENCE: ADA4807, auto "
                            "compensation across each set resistor, no blanket margin, on an array synthesized "
                            "inside the op-amp swing with >= 5 %% NIC headroom per row) or 'previous' (OPA2365, "
                            "1 nF across R2, --nic-margin -0.01, the default +-2.5 V array); see docs/report.md")
        p.add_argument("--nic-margin", type=O.finite, default=None,
                       help="DC-sweep NIC conductance margin (fraction; < 0: NICs stronger than the stars). Default: "
                            "the --nic-design's (0 for reference, -0.01 for previous)")
        p.add_argument("--input-spread", type=O.nonnegative, default=0.1, help="relative spread of the row inputs")
        p.add_argument("--budget", type=O.positive, default=1.0, help="error budget: RMS %% of the output range")
        p.add_argument("--latency-budget", type=O.seconds, default=None,
                       help="settling-time budget (s) for the part choice")
        p.add_argument("--settling-samples", type=O.nonneg_int, default=8,
                       help="dynamic evaluations (op-amp realization, stability, settling) in the main sweep; 0 = off")
        p.add_argument("--part", default=None, help="op-amp of the main sweep (default: the --nic-design's)")
        p.add_argument("--parts", default=",".join(PART_ORDER), help="op-amps compared (comma-separated)")
        p.add_argument("--part-order", default=",".join(PART_ORDER), help="parts from cheapest to dearest")
        p.add_argument("--gbw-spread", type=pct, default=20.0, help="op-amp GBW spread (%%, uniform)")
        p.add_argument("--offset-uv", type=O.number(0.0, unit="uV"), default=200.0,
                       help="op-amp input offset bound (uV, uniform)")
        p.add_argument("--rail-tol", type=pct, default=5.0, help="supply-rail tolerance (%%)")
        p.add_argument("--crosstalk-pf", type=O.number(0.0, unit="pF"), default=0.0,
                       help="main sweep coupling capacitance (pF; 0 = off)")
        p.add_argument("--aggressor-v", type=O.finite, default=3.3, help="PWM aggressor amplitude (V)")
        p.add_argument("--aggressor-hz", type=O.number(0.0, lo_open=True, unit="Hz"), default=100e3,
                       help="PWM aggressor frequency (Hz)")
        p.add_argument("--sample-phase", type=O.number(0.0, 1.0, hi_open=True), default=None,
                       help="ADC sample instant in aggressor periods after its edge, [0, 1) (default: random)")
        p.add_argument("--step", default="rest", help="DAC update: 'rest' (inputs from 0 V) or a fraction, e.g. 0.1")
        p.add_argument("--stop", type=O.seconds, default=2e-3, help="transient horizon (s)")
        p.add_argument("--tolerances", default=",".join(f"{t:g}" for t in TOLERANCES), help="tolerance sweep (%%)")
        p.add_argument("--digipot-bits", default=",".join(str(b) for b in DIGIPOT_BITS), help="digipot sweep (bits)")
        p.add_argument("--digipot-rows", default=None, help="digipot rows (comma-separated; default: state-dependent)")
        p.add_argument("--coupling-pf", default=",".join(f"{c:g}" for c in COUPLING_PF), help="coupling sweep (pF)")
        p.add_argument("--no-progress", action="store_true")
        p.add_argument("--no-error-budget", dest="error_budget", action="store_false",
                       help="skip the error budget by source (each source alone, then all together)")
        p.add_argument("--budget-digipot-bits", type=O.number(1, 32, integer=True), default=8,
                       help="digipot resolution of the error budget's digipot row (bits, default 8)")
        p.add_argument("--budget-crosstalk-pf", type=O.number(0.0, unit="pF"), default=2.0,
                       help="coupling capacitance of the error budget's crosstalk row (pF, default 2)")
        p.add_argument("--budget-sources", default=None,
                       help="error-budget sources to run (comma-separated; default all): resistor tolerance, NIC "
                            "mismatch and margin, digipot resolution, DAC quantization, ADC quantization, op-amp "
                            "offset, op-amp GBW, supply rails, crosstalk")

    def check(self, args):
        from circuitqp.analysis.report import ReportConfig, _check_args
        from circuitqp.fileio import check_output_dir
        check_output_dir(args.out, "--out")
        args.config = ReportConfig(**{k: v for k, v in vars(args).items() if k in ReportConfig.__dataclass_fields__})
        _check_args(args.config)

    def run(self, args):
        from circuitqp.analysis.report import KEY_FIGURES, run_report
        summary = run_report(args.config)
        print(json.dumps({k: summary[k] for k in KEY_FIGURES}))
        return 0


COMMAND = Report()
