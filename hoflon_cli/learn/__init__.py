"""hoflon_cli.learn"""
