"""Kinematic models: definition (spec), loaders (.toml/.jnt/.osim), compiled batched maths."""
