"""TunnelNav benchmarks (``tunnelnav bench``): figures printed and written to docs/benchmarks.md, never asserted."""
