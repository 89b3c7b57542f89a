"""Process mains of the team (DESIGN §1): router, supervisor, agent, plant, recorder."""
