"""TNT trajectory predictor (VectorNet encoder, target-driven three-stage decoder)."""
