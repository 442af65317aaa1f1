"""minifab.agents: composition of control and protocol into courier agents, tools and the CLI."""
