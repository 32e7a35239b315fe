"""The language server of penps (``penps lsp``): diagnostics, hover, definition,
references, rename, completion, document symbols and formatting for ``.penps`` and
``.pep`` files. Needs the ``lsp`` extra (``pip install 'penps[lsp]'``)."""
