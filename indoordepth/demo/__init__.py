"""`make demo` (`python -m indoordepth.demo OUT`): the chain end to end on a synthetic world (`run`),
and its report's tables and charts (`report`, which the learning benchmarks also draw with)."""
