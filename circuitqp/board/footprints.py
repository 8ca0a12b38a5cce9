"""Part catalogue for the PCB export: which real part, KiCad symbol and footprint realizes each part class.

Symbols (and therefore pin numbers) come from KiCad's official symbol libraries as bundled with SKiDL
(``skidl/tools/skidl/libs/*_sklib.py``, converted from ``/usr/share/kicad/symbols``), so no KiCad installation is
needed and pin numbering is KiCad's own; :func:`symbol_pins` checks every pin the exporter uses against the expected
pin name. Footprints are ``Library:Footprint`` names from KiCad's standard footprint libraries.

Part classes (the keys of :data:`DEFAULT_FOOTPRINTS`):

=============== ============================================ ========================================================
class           part                                         footprint
=============== ============================================ ========================================================
resistor        thick/thin-film chip resistor                Resistor_SMD:R_0603_1608Metric
capacitor       100 nF X7R decoupling                        Capacitor_SMD:C_0603_1608Metric
capacitor_bulk  10 uF X5R bulk                               Capacitor_SMD:C_0805_2012Metric
inductor        chip inductor                                Inductor_SMD:L_0805_2012Metric
opamp           TI OPA376AIDBVR (RRIO, 25 uV, 5.5 MHz)       Package_TO_SOT_SMD:SOT-23-5
diode           1N4148W (low leakage; in the superdiode)     Diode_SMD:D_SOD-123
digipot         Microchip MCP4251 (dual, 8-bit, SPI)         Package_SO:TSSOP-14_4.4x5mm_P0.65mm
dac             TI DAC7578 (octal, 12-bit, I2C)              Package_SO:TSSOP-16_4.4x5mm_P0.65mm
connector       2.54 mm pin header, 1 x n                    Connector_PinHeader_2.54mm:PinHeader_1x{n:02d}_P2.54mm_Vertical
=============== ============================================ ========================================================

A mapping passed by the caller may override any class, or a single IR role (``"role:cancel"``) or component
(``"name:R_s_0_1"``); a class mapped to ``None`` (or a component kind with no class, e.g. ``E``/``I``/``X``) raises
:class:`MissingFootprintError`.
"""
from __future__ import annotations

import contextlib
import io
import logging
import os
import re
import sys
from dataclasses import dataclass

from circuitqp.errors import NetlistError

_FP_RE = re.compile(r"^([A-Za-z0-9_][A-Za-z0-9_.+\-]*):([A-Za-z0-9_][A-Za-z0-9_.+\-,]*)$")
#: the one placeholder a footprint may carry: the pin count of a connector, ``{n}`` or ``{n:02d}`` (any other
#: brace is refused: a footprint is never a Python format string)
_N_TOKEN = re.compile(r"\{n(?::0?([1-9])d)?\}")


class FootprintError(NetlistError):
    """A footprint is not of the form ``Library:Footprint``."""


class MissingFootprintError(FootprintError):
    """No footprint (or no PCB part) is mapped for a component."""


DEFAULT_FOOTPRINTS = {
    "resistor": "Resistor_SMD:R_0603_1608Metric",
    "capacitor": "Capacitor_SMD:C_0603_1608Metric",
    "capacitor_bulk": "Capacitor_SMD:C_0805_2012Metric",
    "inductor": "Inductor_SMD:L_0805_2012Metric",
    "opamp": "Package_TO_SOT_SMD:SOT-23-5",
    "diode": "Diode_SMD:D_SOD-123",
    "digipot": "Package_SO:TSSOP-14_4.4x5mm_P0.65mm",
    "dac": "Package_SO:TSSOP-16_4.4x5mm_P0.65mm",
    "connector": "Connector_PinHeader_2.54mm:PinHeader_1x{n:02d}_P2.54mm_Vertical",
}


@dataclass(frozen=True)
class PartSpec:
    """A real part: KiCad symbol ``lib:symbol``, manufacturer part number, and the pins the exporter uses as
    ``function -> (pin number, pin name in the KiCad symbol)``."""

    cls: str
    lib: str
    symbol: str
    mpn: str
    kind: str
    description: str
    pins: dict


PARTS = {
    "resistor": PartSpec("resistor", "Device", "R", "", "resistor", "chip resistor",
                         {"1": ("1", "~"), "2": ("2", "~")}),
    "capacitor": PartSpec("capacitor", "Device", "C", "X7R 16 V", "capacitor", "ceramic capacitor",
                          {"1": ("1", "~"), "2": ("2", "~")}),
    "capacitor_bulk": PartSpec("capacitor_bulk", "Device", "C", "X5R 10 V", "capacitor", "ceramic capacitor",
                               {"1": ("1", "~"), "2": ("2", "~")}),
    "inductor": PartSpec("inductor", "Device", "L", "", "inductor", "chip inductor",
                         {"1": ("1", "~"), "2": ("2", "~")}),
    "opamp": PartSpec("opamp", "Amplifier_Operational", "OPA376xxDBV", "OPA376AIDBVR", "opamp",
                      "single RRIO precision op-amp, 2.2-5.5 V",
                      {"out": ("1", "~"), "v-": ("2", "V-"), "in+": ("3", "+"), "in-": ("4", "-"),
                       "v+": ("5", "V+")}),
    "diode": PartSpec("diode", "Diode", "1N4148W", "1N4148W", "diode", "small-signal switching diode",
                      {"K": ("1", "K"), "A": ("2", "A")}),
    "digipot": PartSpec("digipot", "Potentiometer_Digital", "MCP4251-xxxx-ST", "MCP4251-{rab}E/ST", "digipot",
                        "dual 257-tap SPI digital potentiometer",
                        {"cs": ("1", "~{CS}"), "sck": ("2", "SCK"), "sdi": ("3", "SDI"), "vss": ("4", "VSS"),
                         "p1b": ("5", "P1B"), "p1w": ("6", "P1W"), "p1a": ("7", "P1A"), "p0a": ("8", "P0A"),
                         "p0w": ("9", "P0W"), "p0b": ("10", "P0B"), "wp": ("11", "~{WP}"),
                         "shdn": ("12", "~{SHDN}"), "sdo": ("13", "SDO"), "vdd": ("14", "VDD")}),
    "dac": PartSpec("dac", "Analog_DAC", "DAC7578xPW", "DAC7578SPW", "dac", "octal 12-bit I2C DAC",
                    {"ldac": ("1", "~{LDAC}"), "addr0": ("2", "ADDR0"), "avdd": ("3", "AVDD"),
                     "A": ("4", "VOUTA"), "C": ("5", "VOUTC"), "E": ("6", "VOUTE"), "G": ("7", "VOUTG"),
                     "vref": ("8", "VREFIN"), "clr": ("9", "~{CLR}"), "H": ("10", "VOUTH"),
                     "F": ("11", "VOUTF"), "D": ("12", "VOUTD"), "B": ("13", "VOUTB"), "gnd": ("14", "GND"),
                     "sda": ("15", "SDA"), "scl": ("16", "SCL")}),
}

#: MCP4251 end-to-end resistance options (ohms) and their part-number codes.
DIGIPOT_RAB = {5e3: "502", 10e3: "103", 50e3: "503", 100e3: "104"}
DIGIPOT_STEPS = 256      # R_WB(N) = R_AB * N / 256 + R_W, N = 0..256
DIGIPOT_RW = 75.0        # wiper resistance, ohms (typical at 5 V)
DAC_BITS = 12
DAC_CHANNELS = "ABCDEFGH"
MAX_CONNECTOR_PINS = 40


def connector_spec(n: int) -> PartSpec:
    """1 x n pin header (n = 1..60, KiCad ``Connector_Generic:Conn_01xNN``)."""
    pins = {str(i): (str(i), f"Pin_{i}") for i in range(1, n + 1)}
    return PartSpec("connector", "Connector_Generic", f"Conn_01x{n:02d}", f"PinHeader_1x{n:02d}_P2.54mm",
                    "connector", f"1x{n} 2.54 mm pin header", pins)


def parse_footprint(fp, where: str = "footprint") -> tuple:
    """``"Lib:Name"`` -> ``(lib, name)``; raises :class:`FootprintError` naming ``where``."""
    if not isinstance(fp, str) or not _FP_RE.match(fp):
        raise FootprintError(f"{where}: {fp!r} is not a KiCad footprint of the form 'Library:Footprint'")
    lib, name = fp.split(":", 1)
    return lib, name


def footprint_for(cls: str, mapping: dict, comp=None, n: int | None = None) -> str:
    """Footprint of part class ``cls`` (IR component ``comp`` may be overridden by ``name:``/``role:`` keys)."""
    keys = []
    if comp is not None:
        keys += [f"name:{comp.name}", f"role:{comp.role}"] if comp.role else [f"name:{comp.name}"]
    keys.append(cls)
    for k in keys:
        if k in mapping:
            fp = mapping[k]
            break
    else:
        fp = None
    who = f"component {comp.name} (kind {comp.kind}, role {comp.role or '-'})" if comp is not None else cls
    if not fp:
        raise MissingFootprintError(f"{who}: no footprint mapped for part class {cls!r} "
                                    f"(pass footprints={{{cls!r}: 'Library:Footprint'}})")
    if n is not None:
        fp = expand_footprint(fp, n, where=f"footprint of {who}")
    parse_footprint(fp, where=f"footprint of {who}")
    return fp


def expand_footprint(fp: str, n: int, where: str = "footprint") -> str:
    """``fp`` with its pin-count placeholder (``{n}`` or ``{n:02d}``) replaced by ``n``; any other ``{``/``}``
    raises :class:`FootprintError` (user text is never used as a format string)."""
    out = _N_TOKEN.sub(lambda m: f"{int(n):0{int(m.group(1) or 0)}d}", fp)
    if "{" in out or "}" in out:
        raise FootprintError(f"{where}: {fp!r}: the only placeholder a footprint may carry is {{n}} or {{n:02d}} "
                             "(the connector's pin count)")
    return out


def merged_footprints(user: dict | None) -> dict:
    """Defaults updated by the caller's mapping; every key must be a part class of :data:`DEFAULT_FOOTPRINTS` or
    ``name:COMPONENT`` / ``role:ROLE``, every non-None value must parse as ``Library:Footprint`` (after the
    connector placeholder, :func:`expand_footprint`). Raises :class:`FootprintError` naming the entry."""
    out = dict(DEFAULT_FOOTPRINTS)
    for k, v in (user or {}).items():
        k = str(k)
        if k not in DEFAULT_FOOTPRINTS and not (k.startswith(("name:", "role:")) and len(k) > 5):
            raise FootprintError(f"footprints[{k!r}]: unknown part class (classes: {', '.join(DEFAULT_FOOTPRINTS)}; "
                                 "or name:COMPONENT, role:ROLE)")
        if v is not None:
            if not isinstance(v, str):
                raise FootprintError(f"footprints[{k!r}]: {v!r} is not a KiCad footprint of the form "
                                     "'Library:Footprint'")
            parse_footprint(expand_footprint(v, 1, where=f"footprints[{k!r}]"), where=f"footprints[{k!r}]")
        out[k] = v
    return out


# ---------------------------------------------------------------------------------------------- SKiDL symbols
_SKIDL = None
_LIBTEXT = {}
_TEMPLATES = {}


def skidl_module():
    """Import SKiDL quietly: its import-time warnings about missing KiCad symbol directories are swallowed, its
    console handlers are limited to errors, and the ``*.log``/``*.erc`` files it opens at import are opened in a
    private temporary directory and removed there. (SKiDL opens ``<script>.log`` in the working directory with
    mode "w" and deletes it: it truncated and deleted a user's own ``__init__.log``, and two ``circuitqp kicad``
    runs in one directory raced on it — "FileNotFoundError: __init__.log".)"""
    global _SKIDL
    if _SKIDL is None:
        import tempfile
        with tempfile.TemporaryDirectory(prefix="circuitqp-skidl-") as tmp:
            here = os.getcwd()
            os.chdir(tmp)
            try:
                with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
                    import skidl
                    from skidl.logger import stop_log_file_output
                    stop_log_file_output()       # removes the files by their relative names: still in tmp
            finally:
                os.chdir(here)
        for name in ("skidl", "ERC_Logger"):
            for h in logging.getLogger(name).handlers:
                if isinstance(h, logging.StreamHandler) and not isinstance(h, logging.FileHandler):
                    h.setStream(sys.stderr)
                    h.setLevel(logging.ERROR)
        _SKIDL = skidl
    return _SKIDL


def _symbol_template(lib: str, symbol: str):
    """SKiDL template Part for KiCad symbol ``lib:symbol`` from SKiDL's bundled libraries (only that entry is
    evaluated; importing the whole library module costs seconds)."""
    key = (lib, symbol)
    if key in _TEMPLATES:
        return _TEMPLATES[key]
    sk = skidl_module()
    from skidl import SKIDL, TEMPLATE, Alias, Part, Pin
    from skidl.pin import pin_types
    if lib not in _LIBTEXT:
        path = os.path.join(os.path.dirname(sk.__file__), "tools", "skidl", "libs", f"{lib}_sklib.py")
        with open(path, encoding="utf-8") as fh:
            _LIBTEXT[lib] = fh.read()
    text = _LIBTEXT[lib]
    i = text.find(f"'name':'{symbol}',")
    start = text.rfind("Part(**{", 0, i)
    j = text.find("'unit_defs':", i)
    end = text.find("})", j)
    if i < 0 or start < 0 or j < 0 or end < 0:
        raise MissingFootprintError(f"KiCad symbol {lib}:{symbol} not found in SKiDL's bundled libraries")
    env = {"Part": Part, "Pin": Pin, "Alias": Alias, "SKIDL": SKIDL, "TEMPLATE": TEMPLATE, "pin_types": pin_types}
    tmpl = eval(text[start:end + 2], env)  # noqa: S307 - installed SKiDL library data, not user input
    _TEMPLATES[key] = tmpl
    return tmpl


def symbol_pins(spec: PartSpec) -> dict:
    """``pin number -> pin name`` of the KiCad symbol, after checking each pin in ``spec.pins`` has the expected
    number and name (guards against a library revision renumbering pins)."""
    tmpl = _symbol_template(spec.lib, spec.symbol)
    have = {str(p.num): p.name for p in tmpl.pins}
    for fn, (num, name) in spec.pins.items():
        if have.get(num) != name:
            raise FootprintError(f"KiCad symbol {spec.lib}:{spec.symbol}: pin {num} is {have.get(num)!r}, "
                                 f"expected {name!r} for {fn}")
    return have
