"""The ``penps sim`` command line."""
