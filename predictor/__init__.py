"""TNT trajectory predictor (VectorNet context encoder, scene- or agent-centric; target-driven three-stage decoder).

``from predictor import TNT`` loads torch; ``predictor.metrics`` and ``predictor.selection`` are
numpy only and can be imported without it.
"""

__all__ = ["TNT", "TNTConfig"]


def __getattr__(name):
    if name == "TNT":
        from predictor.tnt import TNT

        return TNT
    if name == "TNTConfig":
        from predictor.config import TNTConfig

        return TNTConfig
    raise AttributeError(f"module 'predictor' has no attribute {name!r}")
