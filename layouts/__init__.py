"""minifab.layouts: the factory layout model, its TOML loader and validation, geometry, the area-conflict rule,
generators, certification for the planar plant, scenario files, and the bundled layouts (``*.toml``, package data)."""
