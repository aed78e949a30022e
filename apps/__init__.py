"""groomfit's command line: thin wrappers that parse arguments and call
:mod:`prior` and :mod:`recon`. One module per command (``cmd_*.py``)."""
