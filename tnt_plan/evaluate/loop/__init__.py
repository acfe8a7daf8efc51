"""Closed-loop episodes: the runner, the drive cell, collisions, faults and their sweep, driving metrics."""
