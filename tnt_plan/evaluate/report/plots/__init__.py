"""The docs' figures, by area: the closed loop (``closed_loop``: scoreboard, planner time, degradation curves),
prediction (``prediction``: reliability, learning curves) and the timing benchmarks (``benchmarks``: predict latency,
QP solvers). ``style`` holds what they share (figures, colours, captions, axes), ``inputs`` what they read.

Every figure is drawn on a ``matplotlib.figure.Figure`` with its own Agg canvas, so importing these modules selects
no backend and touches no pyplot state.
"""
