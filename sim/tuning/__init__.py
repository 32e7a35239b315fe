"""Tuning and robustness campaigns over full-loop runs: the evaluation of a parameter set
(``evaluation``), the executors that run it here, on local workers or on Dask (``executors``),
the searches (``optimizers``), the state folders (``state``), the shared command-line options
(``options``) and the ``tune`` and ``campaign`` commands."""
