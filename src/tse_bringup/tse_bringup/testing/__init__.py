"""Test utilities shipped with the workspace (used by the test suite and the benchmarks)."""
