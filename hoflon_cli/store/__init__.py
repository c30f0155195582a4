"""hoflon_cli.store"""
