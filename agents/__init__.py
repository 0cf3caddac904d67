"""agents: learning code (MADDPG) for weldcell."""
