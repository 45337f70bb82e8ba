"""The studies and the command line: reproduction, solver agreement, benchmarks, sweeps, the GPM study.

The top of the house: it imports allocator, solvers and api; nothing imports it (the console script
`pcw-allocator` is studies.cli:main)."""
