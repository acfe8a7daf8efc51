"""Receding-horizon MPC planner with probability-weighted collision constraints."""
