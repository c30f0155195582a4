"""hoflon_cli.plants"""
