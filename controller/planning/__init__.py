"""Gait and motion planning: pure functions of (model, state, terrain, parameters) -> plans; no clocks, no I/O."""
