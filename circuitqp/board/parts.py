"""Datasheet figures of the board's programmable parts (the ones the KiCad board of ``circuitqp.board.kicad``
places), used for values, quantization and the interface timing of one control step.

* Digipot: Microchip MCP4251 (DS22060, "7/8-Bit Single/Dual SPI Digital POT with Volatile Memory"): 8-bit
  rheostat, 257 wiper positions, R_WB = R_AB * N / 256 + R_W (N = 0..256), R_AB options 5/10/50/100 kohm with
  +-20 % end-to-end tolerance, wiper resistance R_W = 75 ohm typical (5 V), SPI up to 10 MHz, a 16-bit command
  writes one wiper, and the TCON register disconnects a channel's terminals (an open channel).
* DAC: TI DAC7578 (SBAS496A, "12-bit octal, I2C"): 12-bit, 8 channels; one channel update is a start condition,
  address byte, command/access byte and two data bytes with acknowledges = 36 SCL cycles; I2C high-speed mode
  SCL = 3.4 MHz. Output settling is part of the simulated analog settling here (the model steps the DAC output).
  Reference = +5 V, the array ground is mid-rail: the window is +-2.5 V about it, LSB = 5 V / 4096.
* ADC: the MCU's (STM32F405, ST DS8626 "12-bit ADC characteristics"): 12-bit SAR over VREF+ = 3.3 V with the
  array ground at 1.65 V (+-1.65 V), 36 MHz ADCCLK, 3 sampling + 12 conversion cycles (15 cycles, 0.42 us) per
  channel; the readout needs both copies z_j and zn_j of each read variable.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DigipotPart:
    """Rheostat: R = r_wiper + r_ab * code / steps (ohm), code 0..steps; ``open`` code = TCON disconnect."""

    part: str = "MCP4251-104"
    r_ab: float = 100e3
    r_wiper: float = 75.0
    steps: int = 256
    r_ab_tol: float = 0.20          # end-to-end tolerance (fraction)
    spi_hz: float = 10e6            # max SCK
    bits_per_write: int = 16        # one wiper write command
    source: str = "Microchip DS22060 (MCP414X/416X/424X/426X)"


@dataclass(frozen=True)
class DACPart:
    """Voltage DAC: ``bits`` over [v_min, v_max] (V, relative to the array ground)."""

    part: str = "DAC7578"
    bits: int = 12
    v_min: float = -2.5
    v_max: float = 2.5
    i2c_hz: float = 3.4e6
    clocks_per_channel: int = 36
    source: str = "TI SBAS496A (DAC5578/DAC6578/DAC7578)"


@dataclass(frozen=True)
class ADCPart:
    """SAR ADC: ``bits`` over [v_min, v_max] (V, relative to the array ground), ``s_per_channel`` conversion."""

    part: str = "STM32F405 ADC"
    bits: int = 12
    v_min: float = -1.65
    v_max: float = 1.65
    s_per_channel: float = 15 / 36e6
    source: str = "ST DS8626 (STM32F405xx/407xx)"

    @property
    def lsb(self) -> float:
        return (self.v_max - self.v_min) / 2 ** self.bits


MCP4251 = DigipotPart()
MCP4251_5K = DigipotPart(part="MCP4251-502", r_ab=5e3)
DAC7578 = DACPart()
STM32F405_ADC = ADCPart()
