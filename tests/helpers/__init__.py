"""Builders shared by the tests: real frames, raw scenes and shards, test sets, checkpoints, the authors'
files, synthetic worlds, tiny training runs and the faults' process tools. Test files import from here,
never from one another or from conftest."""
