"""Open-loop evaluation of predictors: scores on recorded windows and live scenes, calibration, the constant-speed-lane baseline."""
