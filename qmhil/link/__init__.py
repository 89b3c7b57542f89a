"""MAVLink link of the agent (companion computer) to its autopilot, sans-IO, plus an in-memory pipe."""
