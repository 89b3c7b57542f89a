"""Software-in-the-loop: the PX4 simulator protocol, the mock autopilot process, the orchestrator."""
