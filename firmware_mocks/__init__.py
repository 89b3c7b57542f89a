"""Mock autopilot firmware for SITL.

The mocks behave like PX4 (and later ArduPilot) on the MAVLink wire so that an agent cannot tell
them from a real autopilot, and connect to the plant the way PX4 SITL connects to a simulator
(HIL_SENSOR / HIL_STATE_QUATERNION in, HIL_ACTUATOR_CONTROLS out).

- :mod:`firmware_mocks.core` is the pure flight-control core (attitude and rate loops, mixer).
"""
