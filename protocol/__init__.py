"""minifab.protocol: peer-to-peer reservation of convex areas (sans-I/O core, Zenoh transport, persistence)."""
