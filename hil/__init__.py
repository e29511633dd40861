"""Controller side of the flywheel drive HIL: config, model, control, CAN protocol, service, analysis."""

__version__ = "0.1.0"
