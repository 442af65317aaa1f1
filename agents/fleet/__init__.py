"""Virtual-time fleet simulation: many couriers in one process over a simulated network, and its trajectory cache."""
