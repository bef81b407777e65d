from bake.cli.main import entry

entry()
