"""What every wing's command line shares: arguments with ranges, the examples shown in ``--help``, the
progress line. Shared ground: each wing's own ``cli.py`` imports it, so it imports no wing."""
