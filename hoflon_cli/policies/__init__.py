"""hoflon_cli.policies"""
