"""escher's benchmarks (``escher bench``): loop speed, latency, per-stage cost, scale."""
