"""hoflon_cli.evaluate"""
