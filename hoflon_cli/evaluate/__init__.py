"""Evaluation: episode metrics, closed-loop evaluation episodes and shadow replays of logs."""
