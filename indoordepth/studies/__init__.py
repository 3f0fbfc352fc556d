"""Studies of the model: its parts trained alone against known poses and depth (`diagnostics`)."""
