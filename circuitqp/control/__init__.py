"""Closed-loop MAV control: QP backends (digital and analog circuit), dynamics, scenarios, sweeps."""
