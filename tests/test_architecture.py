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


def test_layers_contract_kept():
    rc, report = _lint_imports()
    assert rc == 0, "import-linter contract broken:\n" + report
    assert "1 kept, 0 broken" in report, report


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
