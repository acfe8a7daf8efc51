"""Benchmarks: predict latency, plan() time, QP backends, ETH/UCY, Argoverse 2."""
