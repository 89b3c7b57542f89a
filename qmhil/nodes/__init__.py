"""Node logic shared by the in-process runner and the processes: supervisor, agent, autopilot glue."""
