"""qmhil: a hardware-in-the-loop bridge for cooperative quadrotor-manipulators."""

__version__ = "0.1.0"
