"""hoflon_cli.data"""
