"""Monte Carlo over variation sources on dask.distributed, with per-sample seeds, incremental JSONL and resume.

    from circuitqp.analysis.montecarlo import run_sweep
    res = run_sweep(qp, [{"name": "resistor_tol", "tol_pct": 1}], samples=1000, out="mc.jsonl")

Each sample i draws from ``SeedSequence(seed, spawn_key=(i,))`` (= ``SeedSequence(seed).spawn(N)[i]``), so it can be
re-run alone with :func:`evaluate_sample`. A sample's circuit is the nominal netlist with the variations applied
(:mod:`circuitqp.board.variations`); it is evaluated by the exact piecewise-linear DC solver
(:func:`circuitqp.sim.dc.solve_dc`, ideal diodes) and compared with the reference solution: the QP optimum
(``circuitqp.reference.solve_reference``) when the sweep has a QP, else the nominal circuit. With
``input_spread`` > 0 every sample also moves the row inputs (relative, uniform) and its reference is the nominal
ideal circuit at those inputs; that spreads the operating point so gain errors can be fitted. With ``dynamic``
(:class:`circuitqp.analysis.dynamic.DynamicConfig`) the first ``dynamic.samples`` samples are also realized with
op-amp NICs and get eigen-stability, settling time and the error at the ADC instant (the realized-stage
variation sources — op-amp GBW, offset, rails, crosstalk — act there).

The output file is JSON lines: one header ``{"type": "header", "config": ..., "config_hash": ...}``, then one
``{"type": "sample", "index", "seed", "spawn_key", "x", "x_ref", "err", "active", "ok", ...}`` per sample, written
and flushed as each chunk finishes (any order). Re-running with the same file resumes: a torn last line is cut,
samples already present are skipped, a header with a different configuration is a :class:`ResumeMismatchError`.

Schedulers: ``None`` (default) starts a ``LocalCluster`` with one single-threaded worker process per core;
``"tcp://HOST:PORT"`` connects to an existing cluster (unreachable -> :class:`SchedulerError` within ``timeout``
seconds, before any sample runs); ``"inline"`` evaluates in this process (no dask; debugging and small runs).
Command line: ``circuitqp montecarlo`` (:mod:`circuitqp.cli.montecarlo`).
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from circuitqp.board import variations as V
from circuitqp.errors import CircuitQPError, InputError
from circuitqp.netlist.ir import Netlist
from circuitqp.parallel import _ADDR, SchedulerError, connect  # noqa: F401  (re-exported)


class SweepError(InputError):
    """Bad sweep parameters (sample count, seed, chunk size, output path)."""


class ResumeMismatchError(InputError):
    """The results file belongs to a sweep with a different configuration."""


# ------------------------------------------------------------------------------------------------ problem
@dataclass
class SweepProblem:
    """Nominal netlist (with readout), reference x_ref (n,), output range (n,) or None, name."""

    netlist: Netlist
    x_ref: np.ndarray
    out_range: np.ndarray | None = None
    name: str = "qp"
    x_nominal: np.ndarray | None = None
    qp: object = None                     # the QP each sample's answer is certified against (None: no certificate)
    cert_tol: object = None               # certificate tolerance (float or {condition: float}); None = "montecarlo"
    meta: dict = field(default_factory=dict)   # how the array was made (e.g. the report's "board" array info)


def prepare(problem, design=None) -> SweepProblem:
    """SweepProblem from a QP (synthesized unless ``design`` is given), a Design, a Netlist with readout, or a
    SweepProblem. The reference is the QP optimum when a QP is known."""
    from circuitqp.qp import QP
    from circuitqp.sim.dc import solve_dc
    if isinstance(problem, SweepProblem):
        return problem
    qp = None
    if isinstance(problem, QP) and isinstance(design, Netlist):
        qp, nl = problem, design
    elif isinstance(problem, QP):
        qp = problem
        if design is None:
            from circuitqp.synth import synthesize
            design = synthesize(qp)
        nl = design.netlist
    elif hasattr(problem, "netlist") and hasattr(problem, "qp"):
        qp, nl = problem.qp, problem.netlist
    elif isinstance(problem, Netlist):
        nl = problem
    else:
        raise SweepError(f"problem {type(problem).__name__}: give a QP, a Design, a Netlist or a SweepProblem")
    if nl.readout is None:
        raise SweepError("the netlist has no readout map: cannot compare with the QP solution")
    x_nom = solve_dc(nl, check=False).readout(nl)
    rng = None
    if qp is not None:
        from circuitqp.reference import solve_reference
        x_ref = np.asarray(solve_reference(qp).x, float)
        lb, ub = np.asarray(qp.lb, float), np.asarray(qp.ub, float)
        r = ub - lb
        rng = np.where(np.isfinite(r), r, np.nan)
        name = qp.name
    else:
        x_ref, name = x_nom, nl.title
    return SweepProblem(nl, x_ref, rng, name, x_nom, qp=qp)


# ------------------------------------------------------------------------------------------------ one sample
def sample_rngs(seed: int, index: int):
    """(inputs rng, variations rng) of sample ``index``: children of SeedSequence(seed, spawn_key=(index,))."""
    ss = np.random.SeedSequence(seed, spawn_key=(index,))
    a, b = ss.spawn(2)
    return np.random.default_rng(a), np.random.default_rng(b)


def evaluate_sample(problem: SweepProblem, variations, seed: int, index: int, input_spread: float = 0.0,
                    dynamic=None) -> dict:
    """Run sample ``index`` alone (same result as inside a sweep): dict record (see module docstring).

    ``dynamic``: a :class:`circuitqp.analysis.dynamic.DynamicConfig` (or its JSON dict); samples with index <
    ``dynamic.samples`` also get the op-amp realization's stability, settling time and ADC-instant error
    (fields ``stable``, ``max_re_1_per_s``, ``settling_time_s``, ``x_dyn``, ``err_dyn``; see
    :func:`circuitqp.analysis.dynamic.evaluate_dynamic`). The realized-stage sources draw from the variations
    generator after the ideal ones, so the DC fields do not depend on ``dynamic``."""
    from circuitqp.sim.dc import solve_dc
    vs = V.parse_variations(variations)
    rng_in, rng_var = sample_rngs(seed, index)
    nom = problem.netlist
    x_ref = problem.x_ref
    rec = {"type": "sample", "index": int(index), "seed": int(seed), "spawn_key": [int(index)]}
    if input_spread > 0:
        nom = V.copy_for_variation(nom)
        srcs = [c for c in nom.by_kind("V") if c.role == "rowsrc"]
        u = rng_in.uniform(-input_spread, input_spread, len(srcs))
        for c, ui in zip(srcs, u):
            c.value = (c.value or 0.0) * (1.0 + ui)
        x_ref = solve_dc(nom, check=False).readout(nom)
    rec["x_ref"] = [float(v) for v in x_ref]
    try:
        nl = V.apply_variations(nom, vs, rng_var)
        dc = solve_dc(nl, check=False)
        x = V.measure(dc.voltages, nl, vs)
        if not np.all(np.isfinite(x)):
            raise CircuitQPError("non-finite readout")
        rec.update(ok=True, x=[float(v) for v in x], err=[float(v) for v in x - x_ref],
                   active=sorted(int(c.meta.get("row", -1)) for c in nl.by_kind("D") if dc.diode_on.get(c.name)))
        rec.update(V.sample_certificate(problem.qp, nl, dc.voltages, x, x_ref, problem.cert_tol,
                                        moved_inputs=input_spread > 0))
    except CircuitQPError as e:   # an inconsistent sample circuit (e.g. no diode state) is a result, not a crash
        rec.update(ok=False, error=f"{type(e).__name__}: {e}", x=None, err=None, active=None,
                   certified=False if problem.qp is not None else None, certificate=None)
        nl = None
    if dynamic is not None:
        from circuitqp.analysis.dynamic import DynamicConfig, evaluate_dynamic
        cfg = DynamicConfig.from_json(dynamic)
        if index < cfg.samples:
            if nl is None:
                nl = V.apply_variations(nom, vs, sample_rngs(seed, index)[1])
            rec["dynamic"] = True
            rec.update(evaluate_dynamic(nl, vs, cfg, rng_var, x_ref, problem.out_range,
                                        keep_wave=index < cfg.waves))
    return rec


def _run_chunk(payload, indices):
    problem, specs, seed, spread, dynamic = payload
    return [evaluate_sample(problem, specs, seed, i, spread, dynamic) for i in indices]


# ------------------------------------------------------------------------------------------------ results file
def _config(problem: SweepProblem, vs, seed, input_spread, dynamic=None) -> dict:
    vals = [[c.name, c.value] for c in problem.netlist.components]
    fp = hashlib.sha256(json.dumps(vals, sort_keys=True).encode()).hexdigest()[:16]
    return {"problem": problem.name, "netlist_sha": fp, "variations": [v.spec() for v in vs], "seed": int(seed),
            "input_spread": float(input_spread), "x_ref": [float(v) for v in problem.x_ref],
            "out_range": None if problem.out_range is None else
            [None if not np.isfinite(v) else float(v) for v in problem.out_range],
            "evaluator": "solve_dc (exact PL DC, ideal diodes)",
            "certificate_tol": V.certificate_tol(problem.cert_tol) if problem.qp is not None else None,
            "dynamic": None if dynamic is None else dynamic.to_json()}


def _hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def read_results(path: str, repair: bool = False) -> tuple:
    """(header dict or None, {index: record}) from a JSONL results file; a torn last line is ignored (and cut from
    the file when ``repair``). Duplicate indices keep the first record."""
    header, recs = None, {}
    if not os.path.exists(path):
        return None, recs
    good = 0
    with open(path, "rb") as fh:
        data = fh.read()
    pos = 0
    for line in data.splitlines(keepends=True):
        if not line.endswith(b"\n"):
            break
        try:
            d = json.loads(line)
        except json.JSONDecodeError:
            break
        pos += len(line)
        good = pos
        if d.get("type") == "header":
            header = header or d
        elif d.get("type") == "sample":
            recs.setdefault(int(d["index"]), d)
    if repair and good < len(data):
        with open(path, "r+b") as fh:
            fh.truncate(good)
    return header, recs


# ------------------------------------------------------------------------------------------------ scheduler
# ------------------------------------------------------------------------------------------------ sweep
@dataclass
class SweepResult:
    """Finished sweep: ``path``, ``header``, ``records`` sorted by index, ``new`` samples run this call."""

    path: str
    header: dict
    records: list = field(default_factory=list)
    new: int = 0
    elapsed_s: float = 0.0

    def errors(self, certified_only: bool = False) -> np.ndarray:
        """Errors x - x_ref (m, n) of the successful samples (only those that passed their certificate when
        ``certified_only``), in index order."""
        return np.array([r["err"] for r in self.records if r["ok"] and (not certified_only or r.get("certified"))],
                        float)

    def summary(self) -> dict:
        """Counts: samples, ok (DC solved), certified / failed_certificate (samples whose answer failed its KKT
        certificate against the QP: flagged, never averaged in silently), uncertified (no QP, moved inputs, or an
        old file), and the worst certificate figures over the solved samples."""
        recs = self.records
        out = {"samples": len(recs), "ok": sum(bool(r.get("ok")) for r in recs),
               "certified": sum(r.get("certified") is True for r in recs),
               "failed_certificate": sum(r.get("certified") is False for r in recs),
               "uncertified": sum(r.get("certified") is None for r in recs)}
        figs = [r["certificate"] for r in recs if r.get("certificate")]
        for k in ("primal_infeasibility", "stationarity", "dual_infeasibility", "complementarity", "rel_error"):
            vals = [float(f[k]) for f in figs if isinstance(f.get(k), (int, float))]
            out[f"max_{k}"] = max(vals) if vals else None
        out["failed_indices"] = [int(r["index"]) for r in recs if r.get("certified") is False][:100]
        return out


def run_sweep(problem, variations, samples: int, out: str, seed: int = 0, scheduler=None,
              n_workers: int | None = None, chunk: int | None = None, input_spread: float = 0.0,
              progress: bool = True, timeout: float = 5.0, design=None, client=None, dynamic=None,
              cert_tol=None) -> SweepResult:
    """Monte Carlo of ``samples`` samples into the JSONL file ``out`` (resumes an existing one).

    problem: QP / Design / Netlist / SweepProblem; variations: list of specs (see variations.parse_variations);
    seed: root seed (int >= 0); scheduler: None (LocalCluster, n_workers = cpu count, 1 thread each), an address,
    or "inline"; client: an open distributed.Client to reuse (overrides scheduler); design: Design or Netlist
    for a QP problem; chunk: samples per dask task (default ~ samples / (8 workers)); input_spread: relative spread of
    the row inputs (0 = fixed operating point); dynamic: DynamicConfig / dict (op-amp realization, stability and
    settling on the first ``dynamic.samples`` samples; needed by the realized-stage sources); cert_tol: tolerance
    of each sample's KKT certificate against the QP (float or {condition: float}; None = 1e-2, the "montecarlo"
    default: a sample off by more than component tolerances explain is flagged ``certified: false`` and counted in
    :meth:`SweepResult.summary`). All inputs are checked before any sample runs."""
    t0 = time.perf_counter()
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples <= 0:
        raise SweepError(f"samples {samples!r} must be a positive integer")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SweepError(f"seed {seed!r} must be an integer >= 0")
    if chunk is not None and (not isinstance(chunk, (int, np.integer)) or chunk <= 0):
        raise SweepError(f"chunk {chunk!r} must be a positive integer")
    if not (np.isfinite(input_spread) and 0 <= input_spread < 1):
        raise SweepError(f"input_spread {input_spread!r} must be a fraction in [0, 1)")
    if scheduler not in (None, "inline") and (not isinstance(scheduler, str) or not _ADDR.match(scheduler)):
        raise SchedulerError(f"scheduler address {scheduler!r}: use tcp://HOST:PORT (or 'inline')")
    d = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(d):
        raise SweepError(f"output folder {d} does not exist")
    prob = prepare(problem, design)
    if cert_tol is not None:
        import dataclasses
        V.certificate_tol(cert_tol)                   # validates (InputError naming the condition)
        prob = dataclasses.replace(prob, cert_tol=cert_tol)
    vs = V.validate_all(prob.netlist, variations)
    dyn = None
    if dynamic is not None:
        from circuitqp.analysis.dynamic import DynamicConfig, realize_sample
        dyn = DynamicConfig.from_json(dynamic)
        real = realize_sample(prob.netlist, dyn, [], np.random.default_rng(0))
        for v in V.realized(vs):
            v.validate(real)
    rz = V.realized(vs)
    if rz and (dyn is None or dyn.samples == 0):
        raise V.VariationError(f"{rz[0].name} acts on the op-amp realization: enable the dynamic evaluation "
                               "(dynamic=DynamicConfig(samples=K > 0))")
    cfg = _config(prob, vs, seed, input_spread, dyn)
    h = _hash(cfg)
    header, done = read_results(out, repair=True)
    if header is not None and header.get("config_hash") != h:
        raise ResumeMismatchError(f"{out} holds a sweep with another configuration (hash {header.get('config_hash')}"
                                  f" != {h}); choose another --out or delete it")
    pending = [i for i in range(int(samples)) if i not in done]
    own = client is None
    cluster = None
    if pending and own:
        client, cluster = connect(scheduler, n_workers, timeout)
    new = 0
    try:
        with open(out, "a", encoding="utf-8") as fh:
            if header is None:
                header = {"type": "header", "config": cfg, "config_hash": h}
                fh.write(json.dumps(header) + "\n")
                fh.flush()
            from tqdm import tqdm
            with tqdm(total=int(samples), initial=int(samples) - len(pending), desc=f"monte carlo {prob.name}",
                      disable=not progress, file=sys.stderr, unit="sample") as bar:
                if pending:
                    nw = 1 if client is None else max(1, len(client.scheduler_info().get("workers", {})))
                    size = chunk or max(1, min(50, len(pending) // (8 * nw) or 1))
                    chunks = [pending[k:k + size] for k in range(0, len(pending), size)]
                    payload = (prob, [v.spec() for v in vs], int(seed), float(input_spread),
                               None if dyn is None else dyn.to_json())
                    for recs in _execute(client, payload, chunks):
                        for r in recs:
                            fh.write(json.dumps(r) + "\n")
                            fh.flush()
                            done[r["index"]] = r
                            new += 1
                        bar.update(len(recs))
    finally:
        if own and client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    records = [done[i] for i in sorted(done) if i < samples]
    return SweepResult(out, header, records, new, time.perf_counter() - t0)


def _execute(client, payload, chunks):
    if client is None:
        for c in chunks:
            yield _run_chunk(payload, c)
        return
    from distributed import as_completed
    # one object under a fresh key: scattering the tuple would scatter its items under content-hash keys, which
    # collide between consecutive sweeps on one client (a released key then vanishes under the next sweep's tasks)
    [pf] = client.scatter([payload], broadcast=True, hash=False)
    futs = [client.submit(_run_chunk, pf, c, pure=False) for c in chunks]
    for fut in as_completed(futs):
        yield fut.result()
