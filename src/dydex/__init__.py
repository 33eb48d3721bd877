"""dydex: dynamic dexterous bimanual handover with multi-agent RL from one head-mounted RGB camera."""

__version__ = "0.1.0"
