"""The command line: the parser, one module per command, where log records go.

Each command module is imported only when its command runs. Arrows: commands import every
other room of controller; nothing imports commands.
"""
