"""The layers contract of docs/architecture.md (``[tool.importlinter]`` in pyproject.toml) holds: every import in
circuitqp points down the layer order, so no package cycle can exist; and every package folder is a regular
package (a namespace folder would be left out of a wheel built by setuptools' find)."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _lint_imports() -> tuple:
    exe = Path(sys.executable).parent / "lint-imports"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-c", "import sys; from importlinter.cli import "
                                                               "lint_imports_command as c; sys.exit(c())"]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    r = subprocess.run(cmd + ["--config", str(ROOT / "pyproject.toml"), "--no-cache"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=300)
    return r.returncode, r.stdout + r.stderr


def _contract_names() -> list:
    import tomllib
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return [c["name"] for c in cfg["tool"]["importlinter"]["contracts"]]


def test_layers_contract_kept():
    """Every contract of pyproject.toml is checked and kept: the package layers, the layer order of
    circuitqp.sim's modules and the no-cycle rule among them (``acyclic_siblings``)."""
    rc, report = _lint_imports()
    assert rc == 0, "import-linter contract broken:\n" + report
    names = _contract_names()
    assert {"circuitqp layers point down", "circuitqp.sim modules point down",
            "no import cycle among circuitqp.sim's modules"} <= set(names)
    for name in names:
        assert f"{name} KEPT" in report, report
    assert f"{len(names)} kept, 0 broken" in report, report


def test_sim_keeps_old_import_paths():
    """The operating point (sim.op) and the PL switching functions (sim.events) moved out of sim.transient to
    break the transient <-> stability/integrator cycles; the old import path still gives the same objects."""
    from circuitqp.sim import events, op, transient
    assert transient.operating_point is op.operating_point
    for name in ("_event_rows", "_event_tols", "_scales", "_factor"):
        assert getattr(transient, name) is getattr(events, name)


def test_every_package_folder_has_init():
    missing = [str(d.relative_to(ROOT)) for d in (ROOT / "circuitqp").rglob("*")
               if d.is_dir() and d.name != "__pycache__" and any(d.glob("*.py")) and not (d / "__init__.py").exists()]
    assert missing == []


def test_devices_declare_their_branches():
    """Every branch-current unknown the setup allocates belongs to a device that declares it (``branch_kind``,
    ``find_branch``): the engines read that declaration instead of testing device classes."""
    from circuitqp.netlist.ir import Component, Netlist
    from circuitqp.sim.mna import Circuit
    nl = Netlist(components=[Component("V", "V1", ("a", "0"), 1.0), Component("R", "R1", ("a", "b"), 1e3),
                             Component("L", "L1", ("b", "c"), 1e-6), Component("C", "C1", ("c", "0"), 1e-9),
                             Component("E", "E1", ("d", "0", "c", "0"), 2.0), Component("R", "R2", ("d", "0"), 1e3),
                             Component("D", "D1", ("c", "0"), model="DI")],
                 models={"DI": ("D", {"IS": 1e-14, "N": 1e-7})})
    ckt = Circuit(nl, diode="ideal")
    branches = {k for k, kind in enumerate(ckt.kinds) if kind == "branch"}
    declared = {d.find_branch(): d.branch_kind for d in ckt.devices if d.find_branch() is not None}
    assert set(declared) == branches
    assert sorted(declared.values()) == ["controlled", "inductor", "source", "switch"]
    assert [d.name for d in ckt.devices if d.ic_kind == "voltage"] == ["C1"]
    assert [d.name for d in ckt.devices if d.ic_kind == "current"] == ["L1"]


def test_engines_do_not_test_device_types():
    """No engine module switches on a device's class name or probes for private attributes."""
    bad = []
    for f in sorted((ROOT / "circuitqp" / "sim").glob("*.py")):
        for ln, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1):
            code = line.split("#", 1)[0]
            if ("__name__ ==" in code and "__main__" not in code) or 'hasattr(d, "br")' in code or ".br]" in code:
                bad.append(f"{f.name}:{ln}: {line.strip()}")
    assert bad == []


def test_engines_do_not_switch_on_component_kinds():
    """No engine module branches on a netlist component's kind letter (``c.kind == "R"``, ``kind in ("V", ...)``):
    the DC and the transient get their equations from the device stamps of the one MNA kernel (sim/mna.py), and
    what a kind means comes from the kind table (netlist.ir.KIND)."""
    import re
    pat = re.compile(r"""\bkind\s*(==|!=|in)\s*[("']""")
    bad = []
    for f in sorted((ROOT / "circuitqp" / "sim").glob("*.py")):
        for ln, line in enumerate(f.read_text(encoding="utf-8").splitlines(), 1):
            code = line.split("#", 1)[0]
            if pat.search(code):
                bad.append(f"{f.name}:{ln}: {line.strip()}")
    assert bad == []


def test_one_mna_kernel():
    """The ideal DC builds no MNA of its own: sim/dc.py reads no component kind or value and stamps nothing itself,
    it takes Y, B and u from the kernel's PortSystem; the two descriptor reductions are one function."""
    src = (ROOT / "circuitqp" / "sim" / "dc.py").read_text(encoding="utf-8")
    assert "PortSystem.from_netlist" in src
    for marker in ("c.kind", "c.value", "Stamper", ".stamp(", "self.Y = "):
        assert marker not in src, marker
    from circuitqp.sim import mna, reduce
    assert mna.reduce_descriptor is reduce.reduce_descriptor
    assert not hasattr(mna, "_eliminate") and not hasattr(mna, "_constraint_rows_dense")
