"""hoflon_cli.evaluate: per-episode metrics and their summaries."""
