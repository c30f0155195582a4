"""hoflon_cli.control"""
