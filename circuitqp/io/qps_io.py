"""QPS / MPS files (free and fixed format) and a free-format writer.

Sections: NAME, OBJSENSE (MIN/MAX), ROWS (N, L, G, E), COLUMNS, RHS, RANGES, BOUNDS, QUADOBJ / QSECTION / QMATRIX,
ENDATA. Header lines start in column 1, data lines are indented; ``*`` starts a comment line.

* Objective: the first N row; further N rows are free rows and ignored. A RHS value on the objective row is the
  negated constant: ``c0 = -rhs``. OBJSENSE MAX negates H, f and c0 (the QP model minimizes).
* Rows: L ``a x <= rhs`` -> A_ineq; G ``a x >= rhs`` -> A_ineq row ``-a x <= -rhs``; E -> A_eq. Default rhs 0.
* RANGES (standard MPS table, R the range value): L -> ``[rhs-|R|, rhs]``; G -> ``[rhs, rhs+|R|]``;
  E -> ``[rhs, rhs+|R|]`` if R > 0, ``[rhs-|R|, rhs]`` if R < 0, equality if R = 0. A two-sided row gives two
  A_ineq rows (upper first); a row whose two sides coincide becomes an A_eq row.
* BOUNDS (default ``0 <= x < inf``): UP, LO, FX, FR, MI, PL. Convention (CPLEX's): UP with a negative value on a
  column whose lower bound was not set explicitly (LO/FX/FR/MI) also sets ``lb = -inf`` (noted in
  ``meta["warnings"]``; some readers keep ``lb = 0`` instead, making the column infeasible). BV/UI/LI (integer) and SC (semi-continuous) are rejected.
* QUADOBJ and QSECTION list one triangle of the Hessian, each off-diagonal entry mirrored (listing both (i, j)
  and (j, i) is an error); QMATRIX lists the full matrix (every off-diagonal entry needs its equal mirror).
  The objective is ``1/2 x'Hx + f'x + c0`` with H the listed matrix.
* RHS, RANGES, BOUNDS values with ``|v| >= 1e20`` are infinite (also ``Inf``/``Infinity``). Only the first
  named RHS, RANGES and BOUNDS set is used (lines without a set name always count). Duplicate entries are
  errors. Integer MARKER blocks are rejected.
* ``fmt="free"`` splits lines on whitespace, which also reads fixed-format files whose names have no spaces;
  ``fmt="fixed"`` cuts the fields at columns 2-3, 5-12, 15-22, 25-36, 40-47, 50-61 (names may hold spaces);
  ``fmt="auto"`` (default) reads free format and falls back to the fixed columns when that fails.
* Comment lines start with ``*`` (after optional blanks); a field after the first starting with ``$`` ends the
  line (the MPS inline comment) unless it is a declared row or column name. Line ends LF, CRLF or CR; tabs
  separate fields in free format; a leading UTF-8 byte-order mark is dropped.

The QP's name is the NAME record (else the file stem), kept as :func:`circuitqp.names.safe_text` (user text
never reaches a netlist or report unfiltered). Errors are ProblemFileError (NonFiniteError for NaN entries) with
``file:LINE:`` in front.
"""
from __future__ import annotations

import math
import os

import numpy as np
import scipy.sparse as sp

from circuitqp.errors import BoundsError, InputError, NonFiniteError, ProblemFileError
from circuitqp.io._common import build_qp, read_text, stem
from circuitqp.qp import QP

MPS_INF = 1e20
SECTIONS = ("NAME", "OBJSENSE", "ROWS", "COLUMNS", "RHS", "RANGES", "BOUNDS", "QUADOBJ", "QSECTION", "QMATRIX",
            "ENDATA")
UNSUPPORTED = {"QCMATRIX": "quadratic constraints", "SOS": "special ordered sets", "INDICATORS": "indicator "
               "constraints", "CSECTION": "cone constraints", "GENCONS": "general constraints",
               "PWLOBJ": "piecewise-linear objectives"}
_FIXED = ((1, 3), (4, 12), (14, 22), (24, 36), (39, 47), (49, 61))
_INTEGER_BOUNDS = {"BV": "binary", "UI": "integer", "LI": "integer", "SC": "semi-continuous"}
_BOUND_TYPES = ("UP", "LO", "FX", "FR", "MI", "PL")


class _Parser:
    def __init__(self, path: str, fmt: str):
        if fmt not in ("free", "fixed"):
            raise ProblemFileError(f"{path}: fmt must be 'free', 'fixed' or 'auto', got {fmt!r}")
        self.path, self.fmt = path, fmt
        self.line = 0
        self.title = None
        self.maximize = False
        self.rows = {}          # name -> index into constraint rows, or -1 objective, -2 free N row
        self.row_names, self.row_types = [], []
        self.obj = None
        self.cols = {}
        self.col_names = []
        self.a_r, self.a_c, self.a_v = [], [], []
        self.seen_a = set()
        self.f = {}
        self.rhs, self.ranges = {}, {}
        self.c0 = 0.0
        self.sets = {"RHS": None, "RANGES": None, "BOUNDS": None}
        self.bnd = {}           # col -> [lb, ub, lb_explicit]
        self.q = {}             # (i, j) -> value as listed
        self.q_kind = None
        self.q_lines = {}
        self.warnings = []
        self.integer = False

    # ---------------------------------------------------------------- helpers
    def err(self, msg, cls=ProblemFileError):
        return cls(f"{self.path}:{self.line}: {msg}")

    def num(self, tok: str, matrix: bool = False) -> float:
        try:
            v = float(tok)
        except ValueError:
            try:
                v = float(tok.replace("D", "E").replace("d", "e"))
            except ValueError:
                raise self.err(f"expected a number, got {tok!r}") from None
        if math.isnan(v):
            raise self.err(f"NaN value {tok!r}", NonFiniteError)
        if matrix:
            if not math.isfinite(v):
                raise self.err(f"matrix entry {tok!r} must be finite", NonFiniteError)
            return v
        if abs(v) >= MPS_INF:
            return math.copysign(math.inf, v)
        return v

    def tokens(self, raw: str) -> list:
        if self.fmt == "free":
            toks = raw.split()
        else:
            toks = [t for t in (raw[a:b].strip() for a, b in _FIXED) if t]
        for k in range(1, len(toks)):
            # MPS: a field after the first starting with '$' begins a comment, unless it is a declared name
            if toks[k].startswith("$") and toks[k] not in self.rows and toks[k] not in self.cols:
                return toks[:k]
        return toks

    def col(self, name: str) -> int:
        j = self.cols.get(name)
        if j is None:
            raise self.err(f"unknown column {name!r}")
        return j

    def row(self, name: str) -> int:
        i = self.rows.get(name)
        if i is None:
            raise self.err(f"unknown row {name!r}")
        return i

    def pairs(self, toks, first, section):
        rest = toks[first:]
        if not rest or len(rest) % 2:
            raise self.err(f"{section}: expected NAME VALUE pairs, got {' '.join(toks)!r}")
        return [(rest[k], rest[k + 1]) for k in range(0, len(rest), 2)]

    def use_set(self, section: str, name) -> bool:
        """True when ``name`` is the first (used) set of ``section``; a line without a set name always counts."""
        if name is None or self.sets[section] in (None, name):
            if name is not None:
                self.sets[section] = name
            return True
        msg = f"{section} set {name!r} ignored (only the first set {self.sets[section]!r} is used)"
        if msg not in self.warnings:
            self.warnings.append(msg)
        return False

    # ---------------------------------------------------------------- sections
    def do_rows(self, toks):
        if len(toks) != 2:
            raise self.err(f"ROWS: expected TYPE NAME, got {' '.join(toks)!r}")
        t, name = toks[0].upper(), toks[1]
        if t not in ("N", "L", "G", "E"):
            raise self.err(f"ROWS: unknown row type {toks[0]!r} (expected N, L, G or E)")
        if name in self.rows:
            raise self.err(f"ROWS: duplicate row name {name!r}")
        if t == "N":
            if self.obj is None:
                self.obj = name
                self.rows[name] = -1
            else:
                self.rows[name] = -2
            return
        self.rows[name] = len(self.row_names)
        self.row_names.append(name)
        self.row_types.append(t)

    def do_columns(self, toks):
        if len(toks) >= 3 and toks[1].strip("'").upper() == "MARKER":
            kind = toks[-1].strip("'").upper()
            if kind == "INTORG":
                raise self.err("integer variables (MARKER INTORG) are not supported: circuitqp solves "
                               "continuous QPs")
            if kind == "INTEND":
                return
            raise self.err(f"unknown MARKER {toks[-1]!r}")
        if len(toks) < 3:
            raise self.err(f"COLUMNS: expected COLUMN ROW VALUE [ROW VALUE], got {' '.join(toks)!r}")
        name = toks[0]
        j = self.cols.get(name)
        if j is None:
            j = self.cols[name] = len(self.col_names)
            self.col_names.append(name)
        for rname, tok in self.pairs(toks, 1, "COLUMNS"):
            i = self.row(rname)
            v = self.num(tok, matrix=True)
            if (i, j) in self.seen_a or (i == -1 and j in self.f):
                raise self.err(f"COLUMNS: duplicate entry for column {name!r}, row {rname!r}")
            if i == -1:
                self.f[j] = v
            elif i >= 0:
                self.seen_a.add((i, j))
                self.a_r.append(i)
                self.a_c.append(j)
                self.a_v.append(v)

    def do_rhs(self, toks, section):
        first = len(toks) % 2  # odd count: a set name leads
        setname = toks[0] if first else None
        pairs = self.pairs(toks, first, section)
        if not self.use_set(section, setname):
            return
        store = self.rhs if section == "RHS" else self.ranges
        for rname, tok in pairs:
            i = self.row(rname)
            v = self.num(tok)
            if i == -2:
                continue
            if i == -1:
                if section == "RANGES":
                    raise self.err(f"RANGES: the objective row {rname!r} cannot have a range")
                if "obj" in store:
                    raise self.err(f"RHS: duplicate entry for row {rname!r}")
                if not math.isfinite(v):
                    raise self.err(f"RHS: objective constant {tok!r} must be finite", NonFiniteError)
                store["obj"] = True
                self.c0 = -v
                continue
            if i in store:
                raise self.err(f"{section}: duplicate entry for row {rname!r}")
            store[i] = (v, self.line)

    def do_bounds(self, toks):
        t = toks[0].upper()
        if t in _INTEGER_BOUNDS:
            raise self.err(f"BOUNDS: bound type {toks[0]} ({_INTEGER_BOUNDS[t]} variable) is not supported: "
                           f"circuitqp solves continuous QPs")
        if t not in _BOUND_TYPES:
            raise self.err(f"BOUNDS: unknown bound type {toks[0]!r} (expected one of {', '.join(_BOUND_TYPES)})")
        needs_value = t in ("UP", "LO", "FX")
        rest = toks[1:]
        if needs_value:
            if len(rest) == 3:
                setname, cname, tok = rest
            elif len(rest) == 2:
                setname, (cname, tok) = None, rest
            else:
                raise self.err(f"BOUNDS: expected {t} [SET] COLUMN VALUE, got {' '.join(toks)!r}")
        else:
            if len(rest) == 1:
                setname, cname = None, rest[0]
            elif len(rest) == 2:  # SET COLUMN, or COLUMN VALUE (value ignored)
                if rest[1] not in self.cols and rest[0] in self.cols:
                    setname, cname = None, rest[0]
                else:
                    setname, cname = rest
            elif len(rest) == 3:
                setname, cname = rest[0], rest[1]
            else:
                raise self.err(f"BOUNDS: expected {t} [SET] COLUMN, got {' '.join(toks)!r}")
            tok = None
        j = self.col(cname)
        v = self.num(tok) if tok is not None else None
        if not self.use_set("BOUNDS", setname):
            return
        b = self.bnd.setdefault(j, [0.0, math.inf, False])
        if t == "UP":
            b[1] = v
            if v < 0 and not b[2]:
                b[0] = -math.inf
                self.warnings.append(f"line {self.line}: UP {v!r} on {cname!r} with no lower bound given: "
                                     f"lower bound set to -inf (CPLEX convention)")
        elif t == "LO":
            b[0], b[2] = v, True
        elif t == "FX":
            if not math.isfinite(v):
                raise self.err(f"BOUNDS: FX value {tok!r} for {cname!r} must be finite", BoundsError)
            b[0], b[1], b[2] = v, v, True
        elif t == "FR":
            b[0], b[1], b[2] = -math.inf, math.inf, True
        elif t == "MI":
            b[0], b[2] = -math.inf, True
        elif t == "PL":
            b[1] = math.inf

    def do_quad(self, toks, kind):
        if len(toks) != 3:
            raise self.err(f"{kind}: expected COLUMN COLUMN VALUE, got {' '.join(toks)!r}")
        i, j = self.col(toks[0]), self.col(toks[1])
        v = self.num(toks[2], matrix=True)
        key = (i, j) if kind == "QMATRIX" else (max(i, j), min(i, j))
        if key in self.q:
            raise self.err(f"{kind}: duplicate entry for ({toks[0]}, {toks[1]})"
                           + ("" if kind == "QMATRIX" else " (one triangle only: (i, j) and (j, i) are the same)"))
        self.q[key] = v
        self.q_lines[key] = self.line

    # ---------------------------------------------------------------- driver
    def parse(self, text: str):
        order = {"NAME": 0, "OBJSENSE": 1, "ROWS": 2, "COLUMNS": 3}
        section = None
        seen = set()
        ended = False
        objsense_pending = False
        for self.line, raw in enumerate(text.splitlines(), start=1):
            if not raw.strip() or raw.lstrip().startswith("*"):
                continue
            if not raw[0].isspace():
                toks = raw.split()
                head = toks[0].upper()
                if head == "OBJSENS":
                    head = "OBJSENSE"
                if head in UNSUPPORTED:
                    raise self.err(f"section {toks[0]} ({UNSUPPORTED[head]}) is not supported")
                if head not in SECTIONS:
                    raise self.err(f"unknown section {toks[0]!r} (expected one of {', '.join(SECTIONS)}; "
                                   f"data lines must be indented)")
                if head in seen or (head in ("QUADOBJ", "QSECTION", "QMATRIX") and self.q_kind):
                    raise self.err(f"section {head} appears twice")
                seen.add(head)
                if head in order and section is not None and order.get(section, 99) > order[head]:
                    raise self.err(f"section {head} must come before {section}")
                if head not in ("NAME", "OBJSENSE", "ROWS", "ENDATA") and "ROWS" not in seen:
                    raise self.err(f"section {head} before ROWS")
                if head not in ("NAME", "OBJSENSE", "ROWS", "COLUMNS", "ENDATA") and "COLUMNS" not in seen:
                    raise self.err(f"section {head} before COLUMNS")
                section = head
                objsense_pending = False
                if head == "ENDATA":
                    ended = True
                    break
                if head == "NAME":
                    self.title = raw[4:].strip() or None
                elif head == "OBJSENSE":
                    if len(toks) > 1:
                        self.set_sense(toks[1])
                    else:
                        objsense_pending = True
                elif head in ("QUADOBJ", "QSECTION", "QMATRIX"):
                    if head == "QSECTION" and len(toks) > 1 and toks[1] != self.obj:
                        raise self.err(f"QSECTION {toks[1]}: quadratic constraints are not supported (only the "
                                       f"objective row {self.obj!r})")
                    self.q_kind = head
                continue
            toks = self.tokens(raw)
            if not toks:
                continue
            if section is None or section == "NAME":
                raise self.err("data line outside any section" if section is None
                               else "unexpected data line after NAME")
            if section == "OBJSENSE":
                if not objsense_pending:
                    raise self.err("OBJSENSE: more than one sense given")
                self.set_sense(toks[0])
                objsense_pending = False
            elif section == "ROWS":
                self.do_rows(toks)
            elif section == "COLUMNS":
                self.do_columns(toks)
            elif section in ("RHS", "RANGES"):
                self.do_rhs(toks, section)
            elif section == "BOUNDS":
                self.do_bounds(toks)
            else:
                self.do_quad(toks, section)
        if not ended:
            raise self.err("missing ENDATA")
        if self.obj is None:
            raise self.err("no objective row (an N row in ROWS)")

    def set_sense(self, tok):
        s = tok.upper()
        if s in ("MIN", "MINIMIZE"):
            self.maximize = False
        elif s in ("MAX", "MAXIMIZE"):
            self.maximize = True
        else:
            raise self.err(f"OBJSENSE: expected MIN or MAX, got {tok!r}")

    # ---------------------------------------------------------------- assembly
    def assemble(self, name) -> QP:
        n, m = len(self.col_names), len(self.row_names)
        A = sp.csr_matrix((np.asarray(self.a_v, float), (np.asarray(self.a_r, int), np.asarray(self.a_c, int))),
                          shape=(m, n))
        A.sort_indices()
        hi = np.zeros(m)
        lo = np.zeros(m)
        eq = np.zeros(m, dtype=bool)
        for i, t in enumerate(self.row_types):
            r = self.rhs.get(i, (0.0, None))[0]
            if i in self.ranges:
                R = abs(self.ranges[i][0])
                if t == "L" or (t == "E" and self.ranges[i][0] < 0):
                    lo[i], hi[i] = r - R, r
                elif t == "G" or (t == "E" and self.ranges[i][0] > 0):
                    lo[i], hi[i] = r, r + R
                else:
                    lo[i] = hi[i] = r
            elif t == "L":
                lo[i], hi[i] = -math.inf, r
            elif t == "G":
                lo[i], hi[i] = r, math.inf
            else:
                lo[i] = hi[i] = r
            if lo[i] > hi[i] or lo[i] == math.inf or hi[i] == -math.inf:
                self.line = self.rhs[i][1]
                raise self.err(f"row {self.row_names[i]!r}: {lo[i]!r} <= a x <= {hi[i]!r} can never hold",
                               BoundsError)
            eq[i] = lo[i] == hi[i]
        # A_ineq rows: per row, upper side then lower side. L rows always keep their upper side and G rows their
        # lower side (even when infinite: a vacuous row), a range adds the other side.
        rows, sign = [], []
        for i, t in enumerate(self.row_types):
            if eq[i]:
                continue
            if t == "L" or math.isfinite(hi[i]):
                rows.append(i)
                sign.append(1.0)
            if t == "G" or math.isfinite(lo[i]):
                rows.append(i)
                sign.append(-1.0)
        rows = np.asarray(rows, int)
        sign = np.asarray(sign, float)
        S = sp.csr_matrix((sign, (np.arange(rows.size), rows)), shape=(rows.size, m))
        A_ineq = (S @ A).tocsr()
        b_ineq = np.where(sign > 0, hi[rows], -lo[rows]) if rows.size else np.zeros(0)
        eq_rows = np.flatnonzero(eq)
        A_eq = A[eq_rows]
        f = np.zeros(n)
        for j, v in self.f.items():
            f[j] = v
        lb = np.zeros(n)
        ub = np.full(n, math.inf)
        for j, (l, u, _) in self.bnd.items():
            lb[j], ub[j] = l, u
        H = self.hessian(n)
        c0 = self.c0
        if self.maximize:
            H, f, c0 = -H, -f, -c0
        meta = {"source": self.path, "format": "qps", "columns": list(self.col_names),
                "ineq_rows": [(self.row_names[i], int(s)) for i, s in zip(rows, sign)],
                "eq_rows": [self.row_names[i] for i in eq_rows], "objective_row": self.obj,
                "objsense": "max" if self.maximize else "min", "warnings": list(self.warnings)}
        return build_qp(self.path, H=H, f=f, A_ineq=A_ineq, b_ineq=b_ineq, A_eq=A_eq, b_eq=hi[eq_rows],
                        lb=lb, ub=ub, c0=c0, name=name or self.title or stem(self.path), meta=meta)

    def hessian(self, n) -> sp.csr_matrix:
        if not self.q:
            return sp.csr_matrix((n, n))
        keys = list(self.q)
        ii = np.fromiter((k[0] for k in keys), int, len(keys))
        jj = np.fromiter((k[1] for k in keys), int, len(keys))
        vv = np.fromiter((self.q[k] for k in keys), float, len(keys))
        if self.q_kind == "QMATRIX":
            for (i, j), v in self.q.items():
                if i != j and self.q.get((j, i)) != v:
                    self.line = self.q_lines[(i, j)]
                    other = self.q.get((j, i))
                    raise self.err(f"QMATRIX: entry ({self.col_names[i]}, {self.col_names[j]}) = {v!r} but "
                                   f"({self.col_names[j]}, {self.col_names[i]}) = "
                                   f"{'missing' if other is None else repr(other)}: QMATRIX lists the full "
                                   f"symmetric matrix")
            return sp.csr_matrix((vv, (ii, jj)), shape=(n, n))
        off = ii != jj
        return sp.csr_matrix((np.concatenate([vv, vv[off]]), (np.concatenate([ii, jj[off]]),
                                                              np.concatenate([jj, ii[off]]))), shape=(n, n))


def load_qps(path, name: str | None = None, fmt: str = "auto") -> QP:
    """Read a QPS/MPS file (see module docstring) into a :class:`QP`; ``name`` defaults to the NAME record,
    then the file stem. ``fmt``: ``"free"``, ``"fixed"`` or ``"auto"`` (default: free format, and when that fails
    with a ProblemFileError the fixed columns, whose names may hold spaces; the free format's error is raised
    when both fail; ``meta["mps_format"]`` says which was read)."""
    text = read_text(path)
    if fmt == "auto":
        try:
            qp = _parse(path, text, name, "free")
        except ProblemFileError as free_exc:
            if type(free_exc) is not ProblemFileError:
                raise                   # NonFiniteError etc.: the fields were read, the data is bad
            try:
                qp = _parse(path, text, name, "fixed")
            except InputError:
                raise free_exc from None
        return qp
    return _parse(path, text, name, fmt)


def _parse(path, text: str, name, fmt: str) -> QP:
    pr = _Parser(os.fspath(path), fmt)
    pr.parse(text)
    qp = pr.assemble(name)
    qp.meta["mps_format"] = fmt
    return qp


def _val(v: float) -> str:
    return repr(float(v))


def write_qps(qp: QP, path) -> None:
    """Write ``qp`` as a free-format QPS file (QUADOBJ, lower triangle) that :func:`load_qps` reads back exactly
    (``repr`` floats). Columns are ``C1..Cn``, rows ``L1..Lp`` (A_ineq, type L) and ``E1..Eq`` (A_eq); +inf in
    b_ineq is written 1e+30. Raises ProblemFileError for a finite |value| >= 1e20 in b or bounds (it would read
    back as infinite)."""
    from circuitqp.fileio import atomic_write_many
    for nm, v in (("b_ineq", qp.b_ineq), ("b_eq", qp.b_eq), ("lb", qp.lb), ("ub", qp.ub)):
        bad = np.flatnonzero(np.isfinite(v) & (np.abs(v) >= MPS_INF))
        if bad.size:
            raise ProblemFileError(f"{os.fspath(path)}: {nm}[{bad[0]}] = {v[bad[0]]!r}: |value| >= 1e20 would "
                                   f"read back as infinite")
    title = "".join(ch if not ch.isspace() else "_" for ch in (qp.name or "qp")) or "qp"
    out = [f"NAME {title}", "ROWS", " N OBJ"]
    out += [f" L L{i + 1}" for i in range(qp.p)]
    out += [f" E E{i + 1}" for i in range(qp.q)]
    out.append("COLUMNS")
    Ai, Ae = qp.A_ineq.tocsc(), qp.A_eq.tocsc()
    Ai.sort_indices()
    Ae.sort_indices()
    for j in range(qp.n):
        c = f"C{j + 1}"
        out.append(f"    {c} OBJ {_val(qp.f[j])}")
        for k in range(Ai.indptr[j], Ai.indptr[j + 1]):
            out.append(f"    {c} L{Ai.indices[k] + 1} {_val(Ai.data[k])}")
        for k in range(Ae.indptr[j], Ae.indptr[j + 1]):
            out.append(f"    {c} E{Ae.indices[k] + 1} {_val(Ae.data[k])}")
    out.append("RHS")
    if qp.c0 != 0.0:
        out.append(f"    RHS OBJ {_val(-qp.c0)}")
    for i, b in enumerate(qp.b_ineq):
        if b != 0.0:
            out.append(f"    RHS L{i + 1} {'1e+30' if np.isposinf(b) else _val(b)}")
    for i, b in enumerate(qp.b_eq):
        if b != 0.0:
            out.append(f"    RHS E{i + 1} {_val(b)}")
    out.append("BOUNDS")
    for j, (l, u) in enumerate(zip(qp.lb, qp.ub)):
        c = f"C{j + 1}"
        if np.isneginf(l) and np.isposinf(u):
            out.append(f" FR BND {c}")
            continue
        if l == u:
            out.append(f" FX BND {c} {_val(l)}")
            continue
        if np.isneginf(l):
            out.append(f" MI BND {c}")
        elif l != 0.0 or u < 0:
            out.append(f" LO BND {c} {_val(l)}")
        if np.isfinite(u):
            out.append(f" UP BND {c} {_val(u)}")
    L = sp.tril(qp.H, format="coo")
    if L.nnz:
        out.append("QUADOBJ")
        order = np.lexsort((L.row, L.col))
        for k in order:
            out.append(f"    C{L.col[k] + 1} C{L.row[k] + 1} {_val(L.data[k])}")
    out.append("ENDATA")
    atomic_write_many({os.fspath(path): "\n".join(out) + "\n"})
