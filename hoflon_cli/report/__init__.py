"""hoflon_cli.report"""
