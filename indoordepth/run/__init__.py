"""The run on disk: its folder, its checkpoint file and the rules of resuming it."""
