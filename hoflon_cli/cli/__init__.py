"""hoflon_cli.cli"""
