"""hoflon_cli.report: tables, figures (physical units from the plant spec), markdown/HTML."""
