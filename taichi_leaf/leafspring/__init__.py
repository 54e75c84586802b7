"""The leaf spring and its stages: spring geometry (TOML), preload, static load, stand cycles, and the
experiments (run.toml) that chain them. Built on the engine; knows nothing of vehicles or roads."""
